"""The whole stack flies: `flightstack sitl` (what `make sitl` runs), split over three hosts,
and two vehicles at once. Every service is a real process started from compose.yaml."""

from __future__ import annotations

import json
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

from harness.processes import ServiceProcess, free_port_base, stack_env, wait_until
from schemas import keys, names
from schemas.codec import encode
from schemas.messages import AttitudeSetpoint, VehicleCommandRequest
from services.cli.sitl.analysis import Goals
from services.cli.sitl.report import write_report
from services.recorder.mcap_sink import read_mcap
from services.runtime import build_config, security
from services.runtime.service import now_us
from tests.support.netns import Hosts, available, up_on_hosts
from tests.support.px4 import free_instances
from tests.support.recording_check import layout_values, validate_recording

# Keys every flight must have recorded (position setpoints are not used by this mission and
# vehicle commands are queries, not samples). The project's sim sends no GPS_RAW_INT yet (no
# sensors/gps) and no HIL_STATE_QUATERNION (px4/ground_truth is PX4 SIH's; the sim's truth is
# sim/ground_truth).
NOT_FROM_THE_SIM = (keys.GPS, keys.PX4_GROUND_TRUTH)


EXPECTED = [t for t in keys.TOPICS
            if t not in (keys.POSITION_SETPOINT, keys.VEHICLE_COMMAND, keys.OPERATOR_COMMAND, keys.SERVICE_STATUS,
                         *NOT_FROM_THE_SIM)]




def _sitl(out: Path, base: int, vehicle: str = "1", instance: int | None = None,
          service_env: dict | None = None, credentials: Path | None = None, *extra: str) -> ServiceProcess:
    """`flightstack sitl` on its own sim instance (never 0: a user's PX4 may use its ports);
    ``service_env`` reaches every service through --env (it overrides compose)."""
    if instance is None:
        (instance,) = free_instances(1)
    env_args = [f"--env={k}={v}" for k, v in (service_env or {}).items()]
    if credentials is not None:
        env_args += ["--credentials", str(credentials)]
    return ServiceProcess(
        [sys.executable, "-m", "services.cli", "sitl", "--output", str(out), "--port-base", str(base),
         "--vehicle", vehicle, "--instance", str(instance), "--timeout", "200", *env_args, *extra],
        stack_env(base, vehicle, **(service_env or {})), f"sitl-{vehicle}",
    )


def _check_flight(summary: dict, mcap: Path, vehicle: str) -> None:
    """Every goal of the flight (summary.json's checks) and the recording's completeness."""
    failed = [c for c, ok in summary["checks"].items() if not ok]
    assert summary["passed"] and not failed, (failed, {k: v for k, v in summary.items() if k != "checks"})
    assert summary["reached_offboard"] and summary["landed_disarmed"] and summary["mission_success"], summary
    rec = read_mcap(mcap)
    for t in EXPECTED:
        assert rec.get(t.key(vehicle)), f"{t.key(vehicle)} missing from the recording"
    for svc in names.SERVICES:
        health = rec.get(keys.health_key(vehicle, svc))
        assert health, f"health of {svc} missing from the recording"
        # flightstack sitl always runs an authenticated mesh: each service as its own identity
        assert health[-1].identity == f"{svc}.{vehicle}", (svc, health[-1].identity)
    # Only this vehicle's keys: vehicles are separated by their key prefix.
    assert all(k.startswith(f"uav/{vehicle}/") for k in rec)
    # Estimates are checked against truth (summary from the recording).
    rmse = summary["estimator_rmse"]
    assert rmse["samples"] > 1000
    assert rmse["z_m"] < 0.2 and rmse["roll_deg"] < 2.0
    # The loop's latency, traced by the bridge on every answering setpoint: each hop, and the total
    # their sum (one clock on one host: no hop negative). Behaviour, not speed (bench/bench_loop.py).
    lat = summary["loop_latency_us"]
    assert lat and lat["traced_setpoints"] > 1000 and lat["clock_skewed_hops"] == 0, lat
    hops = ("bridge_in", "estimator", "controller", "bridge_out")
    assert all(lat[h]["n"] == lat["total"]["n"] == lat["traced_setpoints"] for h in hops), lat
    assert all(0 < lat[h]["p50"] <= lat[h]["p99"] <= lat[h]["max"] for h in (*hops, "total")), lat
    assert max(lat[h]["p50"] for h in hops) < lat["total"]["p50"] <= sum(lat[h]["p99"] for h in hops), lat
    # the bridge's 1 Hz reports are in the recording, their windows adding up to the flight's count
    reports = rec[keys.LOOP_LATENCY.key(vehicle)]
    assert sum(r.window["total"].n for r in reports if "total" in r.window) == lat["total"]["n"]


@pytest.mark.timeout(300)
def test_make_sitl_flight_meets_its_checks(tmp_path):
    out = tmp_path / "flight"
    proc = _sitl(out, free_port_base())
    proc.proc.wait(280)
    log = proc.output()
    assert proc.proc.returncode == 0, log[-4000:]
    summary = json.loads((out / "summary.json").read_text())
    _check_flight(summary, out / "recording.mcap", "1")
    assert (out / "flight.png").stat().st_size > 20_000
    assert "phase MISSION" in log and "flight summary" in log and "PASSED" in log
    # the whole recording as Foxglove reads it: strict JSON, each message valid against its schema
    checked = validate_recording(out / "recording.mcap")
    assert sum(checked.values()) > 20_000 and len(checked) >= 12, checked
    # and its plot redrawn from the recording alone
    replot = ServiceProcess([sys.executable, "-m", "services.cli", "plot", str(out / "recording.mcap"), "--output",
                             str(tmp_path / "replot.png")], stack_env(free_port_base()), "plot")
    assert replot.proc.wait(60) == 0, replot.output()
    assert (tmp_path / "replot.png").stat().st_size > 20_000
    # the shipped Foxglove layout, written by the CLI: every plot and state row drawn from this
    # recording (PX4 SIH's truth aside: the sim's is on sim/ground_truth)
    layout = ServiceProcess([sys.executable, "-m", "services.cli", "layout", "--output", str(tmp_path / "layout.json")],
                            stack_env(free_port_base()), "layout")
    assert layout.proc.wait(60) == 0, layout.output()
    drawn = layout_values(out / "recording.mcap", json.loads((tmp_path / "layout.json").read_text()))
    empty = [p for p, n in drawn.items() if n == 0 and not p.startswith(keys.PX4_GROUND_TRUTH.key("1"))]
    assert not empty, f"layout paths with nothing to draw in a make-sitl recording: {empty}"
    assert summary["versions"]["eclipse-zenoh"]


ATTACK_SEQ = 1_000_000_000  # the attackers' setpoints are numbered from here: no controller gets there


def _attack(router_ep: str, creds: Path, identity: str, target: str, stop: threading.Event,
            tally: dict[str, int]) -> None:
    """One vehicle's controller (its real certificate, through the router) speaking on another
    vehicle's keys for the whole flight: zero-thrust setpoints at 50 Hz, and every 2 s a forced
    disarm in the air and a LAND on the other vehicle's command key."""
    env = {"FLIGHTSTACK_CREDENTIALS": str(creds), "FLIGHTSTACK_IDENTITY": identity, "FLIGHTSTACK_VEHICLE": target,
           "FLIGHTSTACK_ZENOH_MODE": "client", "FLIGHTSTACK_ZENOH_CONNECT": router_ep,
           "FLIGHTSTACK_ZENOH_LISTEN": "none"}
    with zenoh.open(zenoh.Config.from_json5(build_config("intruder", env=env).zenoh_json())) as s:
        seq, next_ask = ATTACK_SEQ, time.monotonic()
        while not stop.wait(0.02):
            seq += 1
            s.put(keys.ATTITUDE_SETPOINT.key(target), encode(AttitudeSetpoint(
                t_us=now_us(), seq=seq, pub_us=now_us(), q_wxyz=(1.0, 0.0, 0.0, 0.0), thrust=0.0)))
            tally["setpoints"] += 1
            if time.monotonic() >= next_ask:
                next_ask += 2.0
                for req in (VehicleCommandRequest(command="disarm", force=True, in_air=True),
                            VehicleCommandRequest(command="land")):
                    req.pub_us = now_us()
                    tally["asked"] += 1
                    tally["answered"] += sum(r.ok is not None for r in s.get(
                        keys.VEHICLE_COMMAND.key(target), payload=encode(req), timeout=0.5))


@pytest.mark.timeout(360)
def test_two_vehicles_fly_at_once_through_one_router_each_controller_attacking_the_other(tmp_path):
    """Two stacks through one router of one deployment (per-vehicle identities); for the whole
    flight each vehicle's controller certificate floods the other vehicle's setpoint key and asks
    its commands. The router lets none of it through: both fly their missions, neither recording
    holds an attacker's setpoint, no attacker's command is answered."""
    base = free_port_base()
    # one deployment: the router and both vehicles' services share a CA (the router enforces the
    # access control, its clients' links are mutual TLS)
    creds = security.create(tmp_path / "credentials", vehicles=("1", "2"))
    router_ep = f"tcp/127.0.0.1:{base + 8}"
    router = ServiceProcess([sys.executable, "-m", "services.cli", "router", "--listen", router_ep,
                             "--credentials", str(creds)], stack_env(base), "router")
    client = {"FLIGHTSTACK_ZENOH_MODE": "client", "FLIGHTSTACK_ZENOH_CONNECT": router_ep,
              "FLIGHTSTACK_ZENOH_LISTEN": "none"}
    flights, attackers, stop = [], [], threading.Event()
    tallies = {v: {"setpoints": 0, "asked": 0, "answered": 0} for v in "12"}
    try:
        for vehicle, instance in zip(("1", "2"), free_instances(2), strict=True):
            out = tmp_path / f"uav{vehicle}"
            # two whole stacks share the 2 cores: this checks two vehicles through one router, not
            # the loop rate, so the IMU streams at 125 Hz (at 250 Hz one CI run settled in 6.3 s)
            flights.append((vehicle, out, _sitl(out, base, vehicle, instance, client, creds,
                                                "--service-args", "px4_bridge=--imu-rate-hz 125")))
        wait_until(lambda: "router: started" in router.output(), 30, "the router")
        for attacker, target in (("1", "2"), ("2", "1")):
            t = threading.Thread(target=_attack, args=(router_ep, creds,
                                                       f"controller.{attacker}", target, stop, tallies[target]),
                                 daemon=True)
            t.start()
            attackers.append(t)
        for _, _, p in flights:
            p.proc.wait(330)
            assert p.proc.returncode == 0, p.output()[-3000:]
        stop.set()
        for t in attackers:
            t.join(10)
        for vehicle, out, _ in flights:
            summary = json.loads((out / "summary.json").read_text())
            _check_flight(summary, out / "recording.mcap", vehicle)
            sent = read_mcap(out / "recording.mcap", topics={keys.ATTITUDE_SETPOINT.key(vehicle)})
            forged = [sp for sp in sent[keys.ATTITUDE_SETPOINT.key(vehicle)] if sp.seq > ATTACK_SEQ]
            tally = tallies[vehicle]
            assert tally["setpoints"] > 500 and tally["asked"] > 10, tally  # the attack ran the whole flight
            assert not forged and tally["answered"] == 0, (vehicle, len(forged), tally)
    finally:
        stop.set()
        for _, _, p in flights:
            p.stop()
        router.stop()


@pytest.mark.timeout(360)
@pytest.mark.skipif(available() is not None, reason=f"network namespaces: {available()}")
def test_flight_split_over_vehicle_companion_and_ground_hosts(tmp_path):
    """vehicle: sim + px4_bridge; companion: estimator + controller; ground: recorder. Zenoh runs
    over veth links with explicit endpoints (the default mesh spanning the three addresses)."""
    placement = {"vehicle": ["sim", "px4_bridge"], "companion": ["estimator", "controller"], "ground": ["recorder"]}
    out = tmp_path / "flight"
    out.mkdir()
    creds = security.create(tmp_path / "credentials")  # cross-host links: mutual TLS
    with Hosts(list(placement)) as hosts:
        # three hosts, mutual TLS, on 2 cores: this checks the topology, not the loop rate, so the
        # IMU streams at 125 Hz (as the two-vehicle test; at 250 Hz one local run settled in 5.2 s)
        procs = up_on_hosts(hosts, placement, out, creds,
                            extra={"companion": ["--exit-code-from", "controller"],
                                   "vehicle": ["--service-args", "px4_bridge=--imu-rate-hz 125"]})
        try:
            procs["companion"].proc.wait(300)
        finally:
            codes = {h: p.stop(20) for h, p in procs.items()}
        logs = {h: p.output() for h, p in procs.items()}
        assert codes["companion"] == 0, logs["companion"][-3000:]
        assert codes["vehicle"] == 0 and codes["ground"] == 0, codes
        # Each host ran only its own services, on its own address.
        assert "px4_bridge" in logs["vehicle"] and "estimator" not in logs["vehicle"]
        assert f"listen=tls/{hosts.addresses['companion']}:7454" in logs["companion"]
    summary = write_report(out, "1", codes["companion"], Goals())
    _check_flight(summary, out / "recording.mcap", "1")


def _service_pids(out: Path) -> dict[str, int]:
    import re

    text = (out / "stack.log").read_text() if (out / "stack.log").exists() else ""
    return {m.group(1): int(m.group(2)) for m in re.finditer(r"^(\w+)\s+\| started \(pid (\d+)\)", text, re.M)}


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except OSError:
        return False


def _in_the_hover(run: ServiceProcess, timeout_s: float = 120) -> None:
    import time

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and run.alive() and "phase MISSION" not in run.output():
        time.sleep(0.1)
    assert run.alive() and "phase MISSION" in run.output(), run.output()[-3000:]


@pytest.mark.timeout(300)
@pytest.mark.parametrize("sig", ["SIGHUP", "SIGKILL"])
def test_a_signal_to_flightstack_sitl_in_flight_leaves_no_service_running(tmp_path, sig):
    """SIGHUP (a closed terminal): the controller commands LAND, the report is written, every service
    stops. SIGKILL: no report, but every service still stops (each holds to its launcher:
    services/runtime/lifeline.py)."""
    import signal
    import time

    out = tmp_path / "flight"
    run = _sitl(out, free_port_base())
    _in_the_hover(run)
    pids = _service_pids(out)
    assert set(pids) == set(names.SERVICES), pids
    t0 = time.monotonic()
    run.signal(getattr(signal, sig))
    if sig == "SIGKILL":
        # each service gets SIGTERM from the kernel and stops as it would on its own SIGTERM: the
        # controller asks PX4 to LAND first (up to its 8 s stop timeout when the bridge is gone too)
        run.proc.wait(5)
        while time.monotonic() - t0 < 10 and any(_alive(p) for p in pids.values()):
            time.sleep(0.05)
        assert not [n for n, p in pids.items() if _alive(p)], "services outlived their SIGKILLed launcher"
        return
    run.proc.wait(60)
    assert run.proc.returncode != 0, run.output()[-2000:]  # not a flight that met its checks
    assert not [n for n, p in pids.items() if _alive(p)]
    # the report of the flight so far is written (the vehicle was left to PX4's LAND: the sim stopped)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["passed"] is False and summary["reached_offboard"], summary
