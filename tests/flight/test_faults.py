"""The fault suite: stalls, kills, holes, a cut and a slow, lossy link, each flown with the real
services as processes on the sim (own instance and ports) and judged on the sim's ground truth
(position, mode, armed). The attacks (rogue sessions, forged commands) are in test_security.py,
MAVLink junk and a spoofed autopilot in test_bridge_sim.py and test_bridge_peer.py, the same
kills on real PX4 in test_px4_real.py.

What "safe" means everywhere here: the vehicle ends on the ground and disarmed, it never came
down faster than 1.5 m/s, and its touchdown was at most 1 m/s.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from harness.processes import (
    ROOT,
    Collector,
    ServiceProcess,
    client,
    free_port_base,
    free_udp_port,
    stack_env,
    wait_until,
)
from schemas import keys
from services.px4 import sitl as px4_sitl
from services.recorder.mcap_sink import read_mcap
from services.sim.params import PX4_PARAM_SPECS
from tests.support.netns import Hosts, available, up_on_hosts
from tests.support.px4 import dropped_udp, free_instances, nft_available, service_pid, sitl

COM_OF_LOSS_T = PX4_PARAM_SPECS["COM_OF_LOSS_T"][0]  # the sim's, as PX4's default


LEASE_S = 10.0  # Zenoh's default transport lease


RECONNECT_TIMEOUT_S = 10.0  # Zenoh's (hard-coded) timeout of one connection attempt


def _stalled(pid: int, seconds: float) -> float:
    """SIGSTOP ``pid`` for ``seconds``; the wall time (µs) it stopped at."""
    t = time.time_ns() // 1000
    os.kill(pid, signal.SIGSTOP)
    try:
        time.sleep(seconds)
    finally:
        os.kill(pid, signal.SIGCONT)
    return t


def _judge_landing(truth: list, after_us: int) -> dict:
    """Safety of what the vehicle did after ``after_us`` (wall µs), from the sim's truth."""
    later = [m for m in truth if m.pub_us >= after_us]
    airborne = [m for m in later if not m.on_ground]
    first_ground = next((i for i, m in enumerate(later) if m.on_ground and i > 0 and not later[i - 1].on_ground), None)
    touchdown = later[first_ground - 1].velocity_ned_m_s[2] if first_ground else None
    return {
        "landed": bool(later) and later[-1].on_ground,
        "disarmed": bool(later) and not later[-1].armed,
        "max_descent_m_s": max((m.velocity_ned_m_s[2] for m in airborne), default=0.0),
        "touchdown_m_s": touchdown,
        "modes": sorted({m.nav_state_name for m in later}),
    }


def _worst_receive_lag_s(recording, topic: str, after_us: int) -> float:
    """The largest delay from publication to the recorder of ``topic``'s messages after
    ``after_us`` (wall µs), from the recording's publish and log times."""
    from mcap.reader import make_reader

    worst_ns = 0
    with open(recording, "rb") as f:
        for _, _, message in make_reader(f).iter_messages(topics=[topic]):
            if message.publish_time >= after_us * 1000:
                worst_ns = max(worst_ns, message.log_time - message.publish_time)
    return worst_ns / 1e9


def _report(name: str, **measured) -> None:
    """The measured outcome, one JSON line (``pytest -s`` shows it; the closing notes quote it)."""
    print(f"FAULT {name} " + json.dumps(measured, default=str))


def _assert_safe(j: dict) -> None:
    assert j["landed"] and j["disarmed"], j
    assert j["max_descent_m_s"] <= 1.5, j
    assert j["touchdown_m_s"] is not None and j["touchdown_m_s"] <= 1.0, j


def _separate_stack(base: int, instance: int, flight_dir: Path) -> list[ServiceProcess]:
    """sim, bridge and estimator each in its own process tree (``flightstack up --only``), so a
    kill of one leaves the others running (the launcher stops a stack when one of it dies)."""
    env = stack_env(base, "1", FLIGHTSTACK_INSTANCE=str(instance),
                    FLIGHTSTACK_MAVLINK_API_PORT=str(px4_sitl.api_port_remote(instance)),
                    FLIGHTSTACK_FLIGHT_DIR=str(flight_dir))
    return [ServiceProcess([sys.executable, "-m", "services.cli", "up", "--only", s], env, f"up-{s}")
            for s in ("sim", "px4_bridge", "estimator")]


def _hosted_hover(tmp_path: Path, hold_s: float) -> tuple[Path, Path, Path]:
    """A flight split over hosts: its folder, the deployment's credentials (cross-host links are
    mutual TLS) and a hover mission holding ``hold_s`` at 3 m."""
    from services.runtime import security

    out = tmp_path / "flight"
    out.mkdir()
    mission = tmp_path / "hover.yaml"
    mission.write_text(f"name: hover\nposition_hold: true\nsteps:\n  - takeoff: 3.0\n  - hold: {hold_s}\n"
                       "  - land: true\n")
    return out, security.create(tmp_path / "credentials"), mission


@contextlib.contextmanager
def _cut(ns: str, peer: str):
    """Every packet between namespace ``ns`` and address ``peer`` dropped (both directions) while
    inside; the link comes back after (so that the services can close their sessions)."""
    table = f"fs_cut_{os.getpid()}"
    nft = ["ip", "netns", "exec", ns, "nft"]
    subprocess.run([*nft, "add", "table", "inet", table], check=True)
    try:
        for chain, hook, field in (("in", "input", "saddr"), ("out", "output", "daddr")):
            subprocess.run([*nft, "add", "chain", "inet", table, chain,
                            f"{{ type filter hook {hook} priority 0 ; policy accept ; }}"], check=True)
            subprocess.run([*nft, "add", "rule", "inet", table, chain, "ip", field, peer, "drop"], check=True)
        yield
    finally:
        subprocess.run([*nft, "delete", "table", "inet", table], check=False)


@pytest.mark.timeout(300)
@pytest.mark.skipif(nft_available() is not None, reason=f"nftables: {nft_available()}")
def test_stalls_and_holes_up_to_half_a_second_are_ridden_through(tmp_path):
    """In the 22 s hold of the `flightstack sitl` flight, 4 s apart: the estimator, the controller
    and the bridge each stopped (SIGSTOP) for 0.5 s, then 0.5 s of the autopilot's MAVLink stream
    dropped. The mission goes on; the altitude holds within 10 cm of where it was through each."""
    (instance,) = free_instances(1)
    out = tmp_path / "flight"
    run = sitl(out, free_port_base(), "--instance", str(instance), "--timeout", "200")
    faults: list[tuple[str, int]] = []

    def inject() -> None:
        deadline = time.monotonic() + 150
        while time.monotonic() < deadline and run.alive() and "phase MISSION / hold 22 s" not in run.output():
            time.sleep(0.1)
        if not run.alive():
            return
        for victim in ("estimator", "controller", "px4_bridge"):
            time.sleep(3.5)
            faults.append((victim, _stalled(service_pid(run, victim), 0.5)))
        time.sleep(3.5)
        with dropped_udp(px4_sitl.api_port_remote(instance)):
            faults.append(("link", time.time_ns() // 1000))
            time.sleep(0.5)

    t = threading.Thread(target=inject, daemon=True)
    t.start()
    run.proc.wait(280)
    t.join(10)
    assert len(faults) == 4, "the faults never ran:\n" + run.output()[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mission_success"] and summary["landed_disarmed"], summary["controller_final_reason"]
    rec = read_mcap(out / "recording.mcap")
    truth = rec[keys.GROUND_TRUTH.key("1")]
    deviations = {}
    for victim, t0 in faults:
        ref = [-m.position_ned_m[2] for m in truth if t0 - 1_000_000 <= m.pub_us < t0]
        during = [-m.position_ned_m[2] for m in truth if t0 <= m.pub_us < t0 + 2_000_000]
        assert ref and during, victim
        deviations[victim] = max(abs(a - sum(ref) / len(ref)) for a in during)
        assert all(m.nav_state_name == "OFFBOARD" for m in truth if t0 <= m.pub_us < t0 + 2_000_000), victim
    _report("ride-through", deviation_m={k: round(v, 4) for k, v in deviations.items()},
            hover_rms_m=summary["hover_rms_m"])
    assert max(deviations.values()) <= 0.10, deviations
    # how each was ridden through: the controller held level over the estimate holes (the
    # estimator's stall, the bridge's, the link's) and knew its own stall for what it was
    ctl = rec[keys.health_key("1", "controller")][-1].counters
    assert ctl["ride_throughs"] >= 3 and ctl["own_stalls"] >= 1, ctl
    log = (out / "stack.log").read_text()
    assert "FAILSAFE" not in log
    assert "behind real time" in log  # the estimator's backlog was filtered, not published
    # nothing stale reached the vehicle: what the bridge refused after the stalls was refused as stale
    bridge = rec[keys.VEHICLE_STATUS.key("1")][-1].setpoint_rejections
    assert set(bridge) <= {"stale"}, bridge


@pytest.mark.timeout(300)
@pytest.mark.parametrize(("victim", "fault", "seconds"), [
    ("estimator", "stop", 1.2),  # longer than the ride-through: the controller commands LAND
    ("controller", "stop", 1.5),  # longer than COM_OF_LOSS_T: PX4's failsafe, never a replay
    ("controller", "kill", 0.0),
    ("px4_bridge", "kill", 0.0),  # nobody speaks for the vehicle: PX4's failsafe
])
def test_a_fault_longer_than_the_ride_through_ends_in_a_controlled_landing(tmp_path, victim, fault, seconds):
    (instance,) = free_instances(1)
    base = free_port_base()
    procs = _separate_stack(base, instance, tmp_path)
    controller = ServiceProcess([sys.executable, "-m", "services.cli", "controller", "--takeoff-alt", "3", "--hold",
                                 "60", "--position-hold"], stack_env(base, "1"), "controller")
    procs.append(controller)
    try:
        with client(base) as c:
            ctl, truth = Collector(), Collector()
            c.subscribe(keys.CONTROLLER_STATUS, ctl)
            c.subscribe(keys.GROUND_TRUTH, truth)
            wait_until(lambda: any(m.mission_step_name == "hold 60 s" for m in ctl.snapshot()), 90, "the hover")
            time.sleep(2.0)
            pid = controller.proc.pid if victim == "controller" else service_pid(
                procs[["sim", "px4_bridge", "estimator"].index(victim)], victim)
            if fault == "stop":
                t0 = _stalled(pid, seconds)
            else:
                t0 = time.time_ns() // 1000
                os.kill(pid, signal.SIGKILL)
            wait_until(lambda: (s := truth.snapshot()) and s[-1].on_ground and not s[-1].armed, 90,
                       "landed and disarmed after the fault")
            j = _judge_landing(truth.snapshot(), t0)
            _assert_safe(j)
            left = next(m for m in truth.snapshot() if m.pub_us >= t0 and m.nav_state_name != "OFFBOARD")
            left_s = (left.pub_us - t0) / 1e6
            after = [(m.nav_state_name, m.armed, m.on_ground) for m in truth.snapshot() if m.pub_us >= left.pub_us]
            # nobody took it back into OFFBOARD while armed (disarmed, the mode may fall back to it)
            back = [i for i, a in enumerate(after) if a[0] == "OFFBOARD" and a[1]]
            assert not back, after[back[0] - 3:back[0] + 3] if back else None
            reasons = [m.reason for m in ctl.snapshot() if m.phase in ("FAILSAFE", "ABORTED")]
            _report(f"{victim}-{fault}-{seconds:g}", left_offboard_after_s=round(left_s, 3), to=left.nav_state_name,
                    **j)
            if victim == "estimator":
                # the controller's LAND, once the estimate went stale (0.6 s), not PX4's failsafe
                assert left.nav_state_name == "AUTO_LAND" and left_s <= 0.6 + 0.3, (left.nav_state_name, left_s)
                assert reasons and "estimate stale" in reasons[0], reasons
            else:
                # PX4's offboard-loss failsafe, on time
                assert COM_OF_LOSS_T - 0.05 <= left_s <= COM_OF_LOSS_T + 0.3, left_s
                if victim == "controller" and fault == "stop":
                    # back from its stall, the controller saw PX4 in charge and stopped commanding
                    wait_until(lambda: any(m.phase == "ABORTED" for m in ctl.snapshot()), 10, "the controller aborting")
                    assert any("left OFFBOARD by itself" in r for r in reasons + [m.reason for m in ctl.snapshot()])
    finally:
        for p in reversed(procs):
            p.stop()


@pytest.mark.timeout(300)
@pytest.mark.skipif(available() is not None, reason=f"network namespaces: {available()}")
@pytest.mark.skipif(nft_available() is not None, reason=f"nftables: {nft_available()}")
def test_a_cut_between_companion_and_vehicle_ends_in_px4s_failsafe_landing(tmp_path):
    """vehicle: sim, bridge, recorder; companion: estimator, controller (mutual TLS between them).
    The link between the two is cut in the hover; the vehicle must land by itself on time."""

    placement = {"vehicle": ["sim", "px4_bridge", "recorder"], "companion": ["estimator", "controller"]}
    out, creds, mission = _hosted_hover(tmp_path, hold_s=60.0)
    with Hosts(list(placement)) as hosts:
        procs = up_on_hosts(hosts, placement, out, creds,
                            extra={"companion": ["--service-args", f"controller=--mission {mission}"]})
        try:
            wait_until(lambda: "hold 60 s" in procs["companion"].output(), 120, "the hover",
                       period_s=0.2)
            time.sleep(3.0)
            with _cut(hosts.namespaces["vehicle"], hosts.addresses["companion"]):
                t_cut = time.time_ns() // 1000
                # 3 m at PX4's landing speed, then the auto-disarm (slower on a loaded machine)
                wait_until(lambda: "PX4: Disarmed by" in procs["vehicle"].output(), 60,
                           "the vehicle disarmed by itself", period_s=0.2)
                # the recorder gets the truth of the disarmed vehicle. Its delivery may stall for up
                # to the 10 s reconnect timeout once the companion's lease expires (10 s after the
                # cut; the README's three-host section): stop only after that has passed
                time.sleep(max(1.0, t_cut / 1e6 + LEASE_S + RECONNECT_TIMEOUT_S + 5.0 - time.time()))
        finally:
            codes = {h: p.stop(20) for h, p in procs.items()}
    assert codes["vehicle"] == 0, procs["vehicle"].output()[-3000:]
    rec = read_mcap(out / "recording.mcap")
    truth = rec[keys.GROUND_TRUTH.key("1")]
    before = [m for m in truth if m.pub_us < t_cut]
    assert before and before[-1].nav_state_name == "OFFBOARD" and not before[-1].on_ground, before[-1:]
    j = _judge_landing(truth, t_cut)
    _assert_safe(j)
    # how late the vehicle's own streams reached its own recorder through the cut: measured and
    # reported, not asserted (the stall is Zenoh's, see the README: 38-68 ms in 6 cuts with the
    # vehicle dialling no one and gossip off, but 3.7-10 s in 5 others)
    lag_s = _worst_receive_lag_s(out / "recording.mcap", keys.GROUND_TRUTH.key("1"), t_cut)
    left = next(m for m in truth if m.pub_us >= t_cut and m.nav_state_name != "OFFBOARD")
    _report("netns-cut", left_offboard_after_s=round((left.pub_us - t_cut) / 1e6, 3), to=left.nav_state_name,
            vehicle_recorder_lag_s=round(lag_s, 3), **j)
    assert (left.pub_us - t_cut) / 1e6 <= COM_OF_LOSS_T + 0.3, (left.pub_us - t_cut) / 1e6
    # nothing reached the vehicle over the cut: the bridge forwarded no setpoint after it
    statuses = rec[keys.VEHICLE_STATUS.key("1")]
    at_cut = max((s for s in statuses if s.pub_us <= t_cut + 100_000), key=lambda s: s.pub_us).setpoints_forwarded
    assert statuses[-1].setpoints_forwarded - at_cut <= 30, (at_cut, statuses[-1].setpoints_forwarded)


# The loss the companion link is flown at: none, only its delay. Measured on this test with loss
# (50 ms each way, QUIC datagrams, IMU 125 Hz unless said): 2 %: our attitude estimate and PX4's
# parted by 15 deg, LAND. Two of ours, both mended (services/estimator/README.md): the filter did
# not propagate the time of samples lost after the bridge; then, with that mended, the hover held
# (estimate within 1-2 deg of the truth) but the touchdown went unseen (no impulse at the lossy
# moment: the estimate sank through the ground at 0.3 m/s for 10 s, hover thrust held on the
# ground, the vehicle tipped 14 deg). With both: the estimate stale for 600 ms (the link itself
# stalled), LAND; 5 %: the same stall; before, 5 % at 50 Hz IMU: once hover 7.6 cm RMS,
# once 5 of 52 setpoints heard in 1.1 s, LAND; 10 %: 13 of 57 heard, LAND; 20 %: the estimator got
# 41 % of the IMU samples, the link ~23 kB/s in all. Every authenticated link Zenoh has (TLS over
# TCP, QUIC, and QUIC's datagrams: RFC 9221 congestion-controls them) backs off on loss: at 20 %
# i.i.d. loss and 100 ms RTT its window collapses.
COMPANION_LINK_LOSS = 0.0


@pytest.mark.timeout(360)
@pytest.mark.skipif(available() is not None, reason=f"network namespaces: {available()}")
def test_a_slow_companion_link_50_ms_each_way_over_quic_still_holds_the_hover(tmp_path):
    """vehicle: sim, bridge; companion: estimator, controller; ground: recorder; the mesh's QUIC
    (`--mesh-link quic`: mutual TLS, the loop's streams best-effort as datagrams, compression).
    Every datagram between companion and vehicle goes through a userspace proxy on the vehicle:
    50 ms one way and COMPANION_LINK_LOSS lost, each direction (the ground's links are clean). The
    hover holds within 15 cm RMS on the sim's truth, and the vehicle lands by itself."""
    from services.cli.sitl.analysis import Goals
    from services.cli.sitl.report import write_report
    from services.runtime.config import MESH_OFFSETS

    placement = {"vehicle": ["sim", "px4_bridge"], "companion": ["estimator", "controller"], "ground": ["recorder"]}
    out, creds, mission = _hosted_hover(tmp_path, hold_s=25.0)
    with Hosts(list(placement)) as hosts:
        vehicle_addr = hosts.addresses["vehicle"]
        # the companion dials the vehicle at a second address of its, where a proxy per port
        # passes each datagram on to the vehicle's services, late and lossy, both ways
        lossy_addr = hosts.add_address("vehicle", 101)
        proxy = str(ROOT / "tests" / "support" / "udp_proxy.py")
        proxies = [ServiceProcess([*hosts.prefix("vehicle"), sys.executable, proxy,
                                   "--listen", f"{lossy_addr}:{7450 + MESH_OFFSETS[name]}",
                                   "--to", f"{vehicle_addr}:{7450 + MESH_OFFSETS[name]}", "--delay-ms", "50",
                                   "--loss", str(COMPANION_LINK_LOSS), "--seed", str(i + 1)],
                                  dict(os.environ), f"proxy-{name}")
                   for i, name in enumerate(placement["vehicle"])]
        procs = {}
        try:
            for px in proxies:
                wait_until(lambda px=px: "proxy" in px.output(), 10, "a proxy")
            quic = {"FLIGHTSTACK_ZENOH_MESH_LINK": "quic"}
            procs = up_on_hosts(hosts, placement, out, creds,
                                extra={"companion": ["--exit-code-from", "controller", "--service-args",
                                                     f"controller=--mission {mission}"],
                                       "vehicle": ["--service-args", "px4_bridge=--imu-rate-hz 125"]},
                                env={"vehicle": quic, "ground": quic,
                                     "companion": {**quic, "FLIGHTSTACK_ZENOH_MESH_PEERS": lossy_addr}})
            procs["companion"].proc.wait(300)
        finally:
            codes = {h: p.stop(20) for h, p in procs.items()}
            for px in proxies:
                px.stop()
    assert codes["companion"] == 0, procs["companion"].output()[-3000:]
    counts = {px.name: json.loads(px.output().strip().splitlines()[-1]) for px in proxies}
    bridge = counts["proxy-px4_bridge"]
    # the loop crossed the proxy (and lost its share): the IMU up, the setpoints down
    assert bridge["up_in"] > 1000 and bridge["down_in"] > 1000, bridge
    for c in counts.values():
        for d in ("up", "down"):
            if c[f"{d}_in"] > 500:
                assert abs(c[f"{d}_dropped"] / c[f"{d}_in"] - COMPANION_LINK_LOSS) <= 0.03, counts
    summary = write_report(out, "1", codes["companion"], Goals())
    _report("slow-companion-link", hover_rms_m=summary["hover_rms_m"], hover_window_s=summary["hover_window_s"],
            touchdown_m_s=summary["touchdown_speed_m_s"], proxies=counts, checks=summary["checks"])
    assert summary["mission_success"] and summary["landed_disarmed"], summary.get("controller_final_reason")
    assert summary["hover_rms_m"] is not None and summary["hover_rms_m"] <= 0.15, summary["hover_rms_m"]
    assert summary["touchdown_speed_m_s"] <= 1.0, summary["touchdown_speed_m_s"]


@pytest.mark.timeout(300)
def test_a_slow_lossy_link_50_ms_and_20_percent_still_holds_the_hover(tmp_path):
    """The autopilot's MAVLink link through a userspace proxy: 50 ms one way and 20 % of the
    datagrams lost, each direction. The `flightstack sitl` flight still meets its mission, and its
    hover holds within 15 cm RMS (on truth)."""
    (instance,) = free_instances(1)
    bridge_port = free_udp_port()
    proxy = ServiceProcess([sys.executable, str(ROOT / "tests" / "support" / "udp_proxy.py"), "--listen",
                            f"127.0.0.1:{px4_sitl.api_port_remote(instance)}", "--to", f"127.0.0.1:{bridge_port}",
                            "--delay-ms", "50", "--loss", "0.2"], dict(os.environ), "proxy")
    out = tmp_path / "flight"
    try:
        wait_until(lambda: "proxy" in proxy.output(), 10, "the proxy")
        run = sitl(out, free_port_base(), "--instance", str(instance), "--timeout", "200",
                   "--env", f"FLIGHTSTACK_MAVLINK_API_PORT={bridge_port}")
        run.proc.wait(280)
    finally:
        proxy.stop()
    counts = json.loads(proxy.output().strip().splitlines()[-1])
    assert counts["up_in"] > 5000 and 0.15 <= counts["up_dropped"] / counts["up_in"] <= 0.25, counts
    assert 0.15 <= counts["down_dropped"] / counts["down_in"] <= 0.25, counts
    summary = json.loads((out / "summary.json").read_text())
    _report("lossy-link", hover_rms_m=summary["hover_rms_m"], hover_window_s=summary["hover_window_s"],
            touchdown_m_s=summary["touchdown_speed_m_s"], proxy=counts, checks=summary["checks"])
    assert summary["mission_success"] and summary["landed_disarmed"], summary["controller_final_reason"]
    assert summary["hover_rms_m"] is not None and summary["hover_rms_m"] <= 0.15, summary["hover_rms_m"]
    assert summary["touchdown_speed_m_s"] <= 1.0, summary["touchdown_speed_m_s"]
