"""The whole stack flies: `flightstack sitl` (what `make sitl` runs), split over three hosts,
and two vehicles at once. Every service is a real process started from compose.yaml."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from harness.processes import ServiceProcess, free_port_base, stack_env
from schemas import keys, names
from services.cli.sitl.analysis import Goals
from services.cli.sitl.report import write_report
from services.recorder.mcap_sink import read_mcap
from services.runtime import security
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
        assert health[-1].identity == svc, (svc, health[-1].identity)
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


@pytest.mark.timeout(360)
def test_two_vehicles_fly_at_once_through_one_router(tmp_path):
    base = free_port_base()
    # one deployment: the router and both vehicles' services share a CA (the router enforces the
    # access control, its clients' links are mutual TLS)
    creds = security.create(tmp_path / "credentials")
    router_ep = f"tcp/127.0.0.1:{base + 8}"
    router = ServiceProcess([sys.executable, "-m", "services.cli", "router", "--listen", router_ep,
                             "--credentials", str(creds)], stack_env(base), "router")
    client = {"FLIGHTSTACK_ZENOH_MODE": "client", "FLIGHTSTACK_ZENOH_CONNECT": router_ep,
              "FLIGHTSTACK_ZENOH_LISTEN": "none"}
    flights = []
    try:
        for vehicle, instance in zip(("1", "2"), free_instances(2), strict=True):
            out = tmp_path / f"uav{vehicle}"
            # two whole stacks share the 2 cores: this checks two vehicles through one router, not
            # the loop rate, so the IMU streams at 125 Hz (at 250 Hz one CI run settled in 6.3 s)
            flights.append((vehicle, out, _sitl(out, base, vehicle, instance, client, creds,
                                                "--service-args", "px4_bridge=--imu-rate-hz 125")))
        for vehicle, out, p in flights:
            p.proc.wait(330)
            assert p.proc.returncode == 0, p.output()[-3000:]
            summary = json.loads((out / "summary.json").read_text())
            _check_flight(summary, out / "recording.mcap", vehicle)
    finally:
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
