"""The stack on real PX4 SITL (SIH), judged on SIH's ground truth: the headline flight with every
goal of the real-PX4 issue, PX4's own position hold beside it, holes in PX4's stream, a service
killed mid-hover, two vehicles on two PX4 instances, and PX4 refusing or missing.

Every test starts its own PX4 on its own instance (never 0) through ``$FLIGHTSTACK_PX4_SITL``;
without it the tests that need PX4 are skipped with the reason. Everything is a real process:
PX4, the services from compose.yaml, real MAVLink over UDP, real Zenoh sessions.
"""

from __future__ import annotations

import itertools
import json
import os
import signal
import socket
import sys
import threading
import time
from pathlib import Path

import pytest

from harness.processes import Collector, ServiceProcess, client, free_port_base, stack_env, wait_until
from schemas import keys
from schemas.messages import VehicleCommandRequest
from services.px4 import sitl as px4_sitl
from services.recorder.mcap_sink import read_mcap
from services.runtime import security
from tests.support.px4 import MavlinkWatch, dropped_udp, free_instances, install, nft_available, service_pid, sitl, up


def _summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


def _goals_met_on_truth(s: dict) -> None:
    """Every goal of the headline flight, on SIH's ground truth, and PX4's own hold of the same
    mission flown after ours and beaten."""
    assert s["truth_source"].startswith("PX4 SIH"), s["truth_source"]
    assert s["reached_offboard"] and s["time_to_offboard_s"] <= 1.5, s["time_to_offboard_s"]
    assert s["hover_rms_m"] <= 0.10, s["hover_rms_m"]
    assert s["step_overshoot_pct"] <= 5.0, s["step_overshoot_pct"]
    assert s["settling_s"] <= 5.0, s["settling_s"]
    assert s["touchdown_speed_m_s"] <= 0.5, s["touchdown_speed_m_s"]
    assert s["landed_disarmed"] and s["mission_success"], s["controller_final_reason"]
    # our estimator against truth, beside EKF2's own error in the same flight
    ours, ekf2 = s["estimator_rmse"], s["px4_estimate_rmse"]
    assert ours["z_m"] <= 0.05 and ours["z_m"] <= ekf2["z_m"] / 2, (ours, ekf2)
    # roll and pitch: better than EKF2's on the same truth, and within 1 deg (on this machine over
    # MAVLink roll 0.50-0.68 deg against EKF2's 1.16-1.78, pitch 0.26-0.30 against 0.45-2.15; over
    # uORB 0.42 / 0.27 against 0.96 / 0.81)
    for axis in ("roll_deg", "pitch_deg"):
        assert ours[axis] <= 1.0 and ours[axis] < ekf2[axis], (axis, ours, ekf2)
    # the loop's latency traced on real PX4 too (over either link), each setpoint's hops summing up
    lat = s["loop_latency_us"]
    assert lat and lat["traced_setpoints"] > 1000 and lat["clock_skewed_hops"] == 0, lat
    assert 0 < lat["total"]["p50"] <= lat["total"]["p99"], lat
    peer = s["px4_hold"]
    assert peer["flew"] and peer["landed_disarmed"], peer
    assert s["checks"]["hold_better_than_px4"] and s["hover_rms_m"] < peer["hover_rms_m"], (s["hover_rms_m"], peer)


def _hole_during_hold(out: Path, instance: int, hole_s: float, px4: px4_sitl.Px4Install) -> tuple[ServiceProcess, dict]:
    """Fly the short mission; 3 s into the 5 m hold drop every datagram PX4 sends the bridge for
    ``hole_s``."""
    run = sitl(out, free_port_base(), "--px4-sitl", str(px4.path), "--instance", str(instance), "--no-px4-hold",
               "--timeout", "150")
    hole = {}

    def watch() -> None:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and run.alive():
            if "phase MISSION / hold 22 s" in run.output():
                time.sleep(3.0)
                with dropped_udp(px4_sitl.api_port_remote(instance)):
                    hole["t"] = time.monotonic()
                    time.sleep(hole_s)
                return
            time.sleep(0.1)

    t = threading.Thread(target=watch, daemon=True)
    t.start()
    run.proc.wait(200)
    t.join(5)
    assert "t" in hole, "the hold never started:\n" + run.output()[-3000:]
    return run, _summary(out)


def _imu_hole_s(out: Path) -> float:
    imu = read_mcap(out / "recording.mcap")[keys.IMU.key("1")]
    t = [m.t_us for m in imu]
    return max(b - a for a, b in itertools.pairwise(t)) / 1e6


def _run_sitl_expecting_error(tmp_path, *args: str, env: dict | None = None) -> tuple[int, str]:
    run = sitl(tmp_path / "flight", free_port_base(), *args, env=env)
    run.proc.wait(60)
    return run.proc.returncode, run.output()


def _fake_build(root: Path, script: str) -> Path:
    (root / "bin").mkdir(parents=True)
    (root / "etc" / "init.d-posix").mkdir(parents=True)
    (root / "etc" / "init.d-posix" / "rcS").write_text("# not PX4\n")
    px4 = root / "bin" / "px4"
    px4.write_text("#!/bin/sh\n" + script)
    px4.chmod(0o755)
    return root


@pytest.mark.timeout(480)
def test_headline_flight_meets_every_goal_on_truth_and_beats_px4s_own_hold(tmp_path):
    px4 = install()
    (instance,) = free_instances(1)
    out = tmp_path / "flight"
    run = sitl(out, free_port_base(), "--px4-sitl", str(px4.path), "--instance", str(instance), "--timeout", "200")
    run.proc.wait(450)
    log = run.output()
    assert run.proc.returncode == 0, log[-5000:]
    s = _summary(out)
    assert s["px4_link"] == "mavlink"
    _goals_met_on_truth(s)
    # PX4's own offboard position hold of the same mission, flown in the same run
    assert Path(s["comparison_plot"]).stat().st_size > 20_000
    # PX4 accepted the landing: no refused disarm, no failsafe of its own
    texts = [m.text for m in read_mcap(out / "recording.mcap").get(keys.STATUSTEXT.key("1"), [])]
    assert not any("Disarming denied" in t for t in texts), texts
    assert not any("Failsafe" in t for t in texts), texts
    assert any(t.startswith("Disarmed by") for t in texts), texts  # disarmed on the ground, PX4 agreeing
    # and PX4 was ours: started on the instance asked for, stopped after (its log kept)
    assert (out / "px4.log").is_file() or (out / "px4_hold" / "px4.log").is_file()
    assert not px4_sitl.px4_running(instance)


@pytest.mark.timeout(480)
def test_the_same_flight_over_uorb_meets_every_goal_on_truth_and_beats_px4s_own_hold(tmp_path):
    """The mission through PX4's Zenoh module (uORB topics in CDR, no MAVLink at all), PX4's own
    hold of it flown the same way after ours; judged on SIH's truth (vehicle_*_groundtruth)."""
    px4 = install()
    if px4.kind != "build":
        pytest.skip("--profile px4-uorb adds PX4 Zenoh publishers: needs a PX4 SITL build folder")
    (instance,) = free_instances(1)
    out = tmp_path / "flight"
    run = sitl(out, free_port_base(), "--profile", "px4-uorb", "--px4-sitl", str(px4.path), "--instance",
               str(instance), "--timeout", "200")
    run.proc.wait(450)
    log = run.output()
    assert run.proc.returncode == 0, log[-5000:]
    s = _summary(out)
    assert s["px4_link"] == "uorb"
    _goals_met_on_truth(s)
    # every sample came over uORB: PX4's sensor_combined, decoded, none refused as another version
    rec = read_mcap(out / "recording.mcap")
    health = [m.counters for m in rec[keys.health_key("1", "px4_bridge")]]
    assert health[-1]["uorb_samples"] > 5000 and health[-1]["uorb_hash_mismatch"] == 0, health[-1]
    assert health[-1]["uorb_malformed"] == 0 and health[-1]["in_hash_mismatch"] == 0, health[-1]
    assert health[-1]["uorb_seq_gaps"] <= 0.01 * health[-1]["uorb_samples"], health[-1]  # loopback: ~none lost
    assert not rec.get(keys.STATUSTEXT.key("1")), "a MAVLink status text: the flight was not uORB only"
    assert "PX4's Zenoh module connected to the bridge" in log
    assert not px4_sitl.px4_running(instance)


@pytest.mark.timeout(300)
@pytest.mark.skipif(nft_available() is not None, reason=f"nftables: {nft_available()}")
def test_a_half_second_hole_in_px4s_stream_does_not_end_the_flight(tmp_path):
    px4 = install()
    (instance,) = free_instances(1)
    run, s = _hole_during_hold(tmp_path / "flight", instance, 0.5, px4)
    # ridden through: the flight meets every goal (the hole lands inside the judged hold), and the
    # height moved no more than 10 cm from where it held before the hole (SIH's truth)
    assert s["mission_success"] and s["landed_disarmed"], s["controller_final_reason"]
    assert run.proc.returncode == 0, ({c for c, ok in s["checks"].items() if not ok}, run.output()[-4000:])
    rec = read_mcap(tmp_path / "flight" / "recording.mcap")
    truth = rec[keys.PX4_GROUND_TRUTH.key("1")]
    imu = rec[keys.IMU.key("1")]
    gap = max(itertools.pairwise(imu), key=lambda p: p[1].t_us - p[0].t_us)
    t0_us, t1_us = gap[0].pub_us, gap[1].pub_us  # the hole, on the host's clock
    before = [-m.position_ned_m[2] for m in truth if t0_us - 2_000_000 <= m.pub_us < t0_us]
    after = [-m.position_ned_m[2] for m in truth if t0_us <= m.pub_us < t1_us + 3_000_000]
    held = sum(before) / len(before)
    excursion = max(abs(h - held) for h in after)
    assert excursion <= 0.10, f"the height moved {excursion:.3f} m through the hole"
    # the hole happened, in PX4's sample time: SIH's lockstep clock slips while the host stalls
    # (sih.cpp never catches up), so 0.5 s of wall time measured 0.38-0.5 s there
    assert 0.3 <= _imu_hole_s(tmp_path / "flight") <= 1.0


@pytest.mark.timeout(300)
@pytest.mark.skipif(nft_available() is not None, reason=f"nftables: {nft_available()}")
def test_a_hole_longer_than_the_staleness_limit_ends_in_a_controlled_landing(tmp_path):
    px4 = install()
    (instance,) = free_instances(1)
    run, s = _hole_during_hold(tmp_path / "flight", instance, 1.5, px4)
    assert run.proc.returncode != 0  # the mission did not complete ...
    assert not s["mission_success"]
    assert "estimate stale" in s["controller_final_reason"], s["controller_final_reason"]
    assert s["landed_disarmed"], s  # ... but PX4 landed it and disarmed
    assert s["touchdown_speed_m_s"] is not None and s["touchdown_speed_m_s"] <= 1.0, s["touchdown_speed_m_s"]


@pytest.mark.timeout(300)
@pytest.mark.parametrize("victim", ["controller", "estimator", "px4_bridge"])
def test_a_service_killed_mid_hover_ends_landed_and_disarmed(tmp_path, victim):
    px4 = install()
    (instance,) = free_instances(1)
    base = free_port_base()
    proc = px4_sitl.start(px4, instance)
    procs: list[ServiceProcess] = []
    watch = None
    try:
        for svc in ("px4_bridge", "estimator"):
            procs.append(up(svc, base, instance, tmp_path))
        ctl_env = stack_env(base, "1")
        controller = ServiceProcess([sys.executable, "-m", "services.cli", "controller", "--takeoff-alt", "3",
                                     "--hold", "60", "--position-hold"], ctl_env, "controller")
        procs.append(controller)
        with client(base) as c:
            ctl, status, truth, texts = Collector(), Collector(), Collector(), Collector()
            c.subscribe(keys.STATUSTEXT, texts)
            c.subscribe(keys.CONTROLLER_STATUS, ctl)
            c.subscribe(keys.VEHICLE_STATUS, status)
            c.subscribe(keys.PX4_GROUND_TRUTH, truth)
            wait_until(lambda: any(m.mission_step_name == "hold 60 s" for m in ctl.snapshot()), 90,
                       "the hover at 3 m")
            time.sleep(3.0)
            assert -truth.snapshot()[-1].position_ned_m[2] > 2.5
            # PX4's offboard-loss timeout, as this PX4 has it (src/modules/commander/commander_params.c)
            loss = c.query(keys.VEHICLE_COMMAND, VehicleCommandRequest(command="get_param", param_name="COM_OF_LOSS_T"),
                           timeout_s=8.0)
            assert loss.ok, loss.message
            failsafe_within_s = loss.param_value + 0.3
            t_kill_us = time.time_ns() // 1000
            if victim == "controller":
                controller.kill()
            else:
                os.kill(service_pid(procs[0 if victim == "px4_bridge" else 1], victim), signal.SIGKILL)
            t_kill = time.monotonic()
            if victim == "px4_bridge":
                # nobody speaks for PX4 on Zenoh now: watch it on its own link
                time.sleep(0.5)
                watch = MavlinkWatch(instance, ground_alt_m=489.4)
                while time.monotonic() - t_kill < 150 and (watch.armed is None or watch.armed):
                    watch.poll(0.5)
                assert watch.armed is False, f"PX4 still armed {time.monotonic() - t_kill:.0f} s after the kill"
                assert abs(watch.alt_m) < 0.5 and watch.vz_m_s == 0.0, (watch.alt_m, watch.vz_m_s)
                assert watch.max_descent_m_s <= 1.0, watch.max_descent_m_s
                # PX4's own failsafe, said no later than COM_OF_LOSS_T + 0.3 s after the kill (its mode
                # shows only at HEARTBEAT's 1 Hz, which PX4 will not change; its text comes at once)
                said = next((t for t, text in watch.timed_texts if "Failsafe activated" in text), None)
                assert said is not None, watch.texts
                assert said - t_kill <= failsafe_within_s, f"'Failsafe activated' {said - t_kill:.2f} s after the kill"
                print(f"\n{victim} killed: 'Failsafe activated' {said - t_kill:.2f} s after, descent at most "
                      f"{watch.max_descent_m_s:.2f} m/s")
                assert any(name != "OFFBOARD" for _, name in watch.modes), watch.modes
                return
            wait_until(lambda: (s := status.snapshot()) and not s[-1].armed, 150, "PX4 disarmed after the kill")
            tr = [m for m in truth.snapshot() if m.pub_us >= time.time_ns() // 1000 - 200e6]
            assert tr[-1].on_ground, tr[-1]
            descent = max(m.velocity_ned_m_s[2] for m in truth.snapshot() if not m.on_ground)
            assert descent <= 1.0, f"fell at {descent:.2f} m/s"  # a controlled landing, not a fall
            # the failsafe no later than COM_OF_LOSS_T + 0.3 s after the kill: PX4's own ("Failsafe
            # activated": its mode shows only at HEARTBEAT's 1 Hz), or the controller's FAILSAFE (LAND)
            if victim == "controller":
                said = next((m for m in texts.snapshot() if m.pub_us > t_kill_us and "Failsafe activated" in m.text),
                            None)
                assert said is not None, [m.text for m in texts.snapshot()]
                after_s = (said.pub_us - t_kill_us) / 1e6
            else:
                landing = next((m for m in ctl.snapshot() if m.pub_us > t_kill_us and m.phase == "FAILSAFE"), None)
                assert landing is not None, "the controller never handed over"
                after_s = (landing.pub_us - t_kill_us) / 1e6
            assert after_s <= failsafe_within_s, f"the failsafe {after_s:.2f} s after the kill"
            print(f"\n{victim} killed: failsafe {after_s:.2f} s after, descent at most {descent:.2f} m/s")
            modes = {m.nav_state_name for m in status.snapshot()}
            if victim == "controller":
                assert modes & {"AUTO_RTL", "AUTO_LAND", "DESCEND"}, modes  # PX4's own offboard-loss failsafe
            else:
                reasons = [m.reason for m in ctl.snapshot() if m.phase == "FAILSAFE"]
                assert reasons and "estimate stale" in reasons[0], reasons
                assert "AUTO_LAND" in modes, modes  # the controller's LAND
    finally:
        if watch is not None:
            watch.close()
        for p in reversed(procs):
            p.stop()
        proc.stop()


@pytest.mark.timeout(420)
def test_two_vehicles_on_two_px4_instances_fly_at_once_through_one_router(tmp_path):
    px4 = install()
    instances = free_instances(2)
    base = free_port_base()
    # one deployment: the router and both stacks share a CA; the router enforces the access control
    creds = security.create(tmp_path / "credentials", vehicles=("1", "2"))
    router_ep = f"tcp/127.0.0.1:{base + 8}"
    router = ServiceProcess([sys.executable, "-m", "services.cli", "router", "--listen", router_ep,
                             "--credentials", str(creds)], stack_env(base), "router")
    zenoh = {"FLIGHTSTACK_ZENOH_MODE": "client", "FLIGHTSTACK_ZENOH_CONNECT": router_ep,
             "FLIGHTSTACK_ZENOH_LISTEN": "none"}
    runs = []
    try:
        for vehicle, instance in zip(("1", "2"), instances, strict=True):
            out = tmp_path / f"uav{vehicle}"
            env_args = [f"--env={k}={v}" for k, v in zenoh.items()]
            # two PX4s and two whole stacks at PX4's 250 Hz IMU fill both cores of the CI machine (the
            # estimators fall 100+ ms behind, the bridges refuse the late setpoints, the controllers
            # hand over to PX4): what is tested here is two vehicles sharing one router, so the IMU
            # streams at 125 Hz, about half the load
            runs.append((vehicle, out, sitl(out, base, "--px4-sitl", str(px4.path), "--instance", str(instance),
                                            "--vehicle", vehicle, "--no-px4-hold", "--timeout", "240", *env_args,
                                            "--credentials", str(creds),
                                            "--service-args", "px4_bridge=--imu-rate-hz 125",
                                            env=zenoh)))
        for vehicle, out, run in runs:
            run.proc.wait(400)
            s = _summary(out)
            assert s["mission_success"] and s["landed_disarmed"], (vehicle, s["controller_final_reason"])
            rec = read_mcap(out / "recording.mcap")
            assert all(k.startswith(f"uav/{vehicle}/") for k in rec), sorted(rec)
            assert s["hover_rms_m"] <= 0.10, s["hover_rms_m"]
    finally:
        for _, _, run in runs:
            run.stop(20)
        router.stop()


@pytest.mark.timeout(120)
def test_px4_refusing_to_arm_is_reported_with_its_reason(tmp_path):
    """A PX4 without a compass (its SIH magnetometer off) refuses every arming ("Arming denied:
    Resolve system health failures first", "Preflight Fail: Found 0 compass"): the controller must
    end with one line saying so, PX4's own words included, the vehicle never armed."""
    px4 = install()
    (instance,) = free_instances(1)
    base = free_port_base()
    params = tmp_path / "params.toml"
    params.write_text("[sequencer]\nprearm_wait_max_s = 2.0\nmax_retries = 1\n")
    proc = px4_sitl.start(px4, instance, params={"SENS_EN_MAGSIM": 0})
    bridge = up("px4_bridge", base, instance, tmp_path)
    estimator = up("estimator", base, instance, tmp_path)
    ctl = ServiceProcess([sys.executable, "-m", "services.cli", "controller", "--params", str(params)],
                         stack_env(base), "controller")
    try:
        ctl.proc.wait(90)
        log = ctl.output()
        assert ctl.proc.returncode == 3, log[-3000:]
        line = next(ln for ln in log.splitlines() if "ABORTED: gave up arming" in ln)
        assert "PX4 refused arming: " in line and "Arming denied: Resolve system health failures first" in line, line
        assert "compass" in line, line
        assert "command arm -> refused" in log and "command arm -> ok" not in log
    finally:
        for p in (ctl, estimator, bridge):
            p.stop()
        proc.stop()


def test_a_missing_px4_is_one_clear_line(tmp_path):
    code, out = _run_sitl_expecting_error(tmp_path, "--px4-sitl", str(tmp_path / "nowhere"))
    assert code == 2
    assert f"--px4-sitl={tmp_path / 'nowhere'}: no such file or folder" in out
    # and --profile px4 with nothing running and nothing to start says what to do
    code, out = _run_sitl_expecting_error(tmp_path, "--profile", "px4", "--instance", "57",
                                          env={px4_sitl.ENV_VAR: ""})
    assert code == 2 and "no PX4 SITL runs on instance 57" in out and "--px4-sitl" in out, out


def test_a_px4_that_dies_at_startup_is_one_clear_line_with_its_log(tmp_path):
    build = _fake_build(tmp_path / "px4", "echo 'ERROR [px4] no simulator: cannot start'\nexit 1\n")
    code, out = _run_sitl_expecting_error(tmp_path, "--px4-sitl", str(build), "--instance", "58")
    assert code == 1, out
    assert "PX4 SITL instance 58 exited during startup" in out and "no simulator: cannot start" in out, out


def test_a_busy_px4_port_is_one_clear_line(tmp_path):
    build = _fake_build(tmp_path / "px4", "sleep 30\n")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", px4_sitl.api_port_px4(59)))
        code, out = _run_sitl_expecting_error(tmp_path, "--px4-sitl", str(build), "--instance", "59")
    assert code == 1, out
    assert f"cannot start PX4 SITL instance 59: UDP port {px4_sitl.api_port_px4(59)} already bound" in out, out
