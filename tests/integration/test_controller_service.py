"""The controller service as a real process against scripted real Zenoh peers.

The test process plays bridge and estimator on a real Zenoh session: it serves the command
queryable (scripted PX4 answers, including refusals with reason texts), publishes VehicleStatus
(mode and armed bit on a 1 Hz "heartbeat", as PX4), StatusText, and EstimatorState at 250 Hz
from a point mass driven by the thrust the controller publishes while "armed in OFFBOARD". Its
land detector is PX4's where landing depends on it: landed only on the ground at thrust <= 0.09
(for LAND_DETECT_S), a disarm is refused before ("Disarming denied: not landed"), and PX4
disarms by itself AUTO_DISARM_S after it concluded landed (COM_DISARM_LAND), once it took off.
"""

from __future__ import annotations

import math
import signal
import threading
import time

import pytest

from harness.processes import Collector, ServiceProcess, client, free_port_base, stack_env, wait_until
from harness.vehicle_model import RESULT_NAMES, VehicleModel
from schemas import keys
from schemas.messages import (
    EstimatorHealth,
    EstimatorState,
    LinkStats,
    StatusText,
    VehicleCommandResult,
    VehicleStatus,
)
from services.controller.sequencer_config import SequencerConfig
from services.px4.modes import NAV_STATE_NAMES

NAV = {name: nav for nav, name in NAV_STATE_NAMES.items()}  # PX4's nav_state numbers, by name


UPTIME0_S = 60.0  # the scripted PX4 booted a minute ago (no boot wait in the controller)


LAND_DETECT_S = 0.5


AUTO_DISARM_S = 2.0


class FakeVehicle(VehicleModel):
    """Bridge + PX4 + estimator on a real Zenoh session: the shared PX4 model
    (harness/vehicle_model.py) in real time, its commander answering the controller's queries."""

    def __init__(self, base: int, arm_refusals: int = 0, land_refusals: int = 0) -> None:
        # PX4 refuses OFFBOARD and arming without a setpoint in the last 0.5 s (COM_OF_LOSS_T)
        super().__init__(hover=0.49, land_detect_s=LAND_DETECT_S, auto_disarm_s=AUTO_DISARM_S, signal_timeout_s=0.5)
        self.svc = client(base, name="fakestack")
        self.lock = threading.Lock()
        self.arm_refusals = arm_refusals
        self.land_refusals = land_refusals
        self.commands: list[tuple[float, str, str | None]] = []
        self.setpoint_times: list[float] = []
        self.sample_times: list[tuple[int, bool]] = []  # (sample_t_us, armed in OFFBOARD) of each setpoint
        self.estimate_t_us: set[int] = set()  # every estimate published
        self.disarm_refusals: list[str] = []
        self.bad_setpoints: list = []  # checked in the test body (a subscriber callback cannot fail a test)
        self.estimates_on = True
        self.stop = threading.Event()
        self.statuses = Collector()

    def __enter__(self) -> FakeVehicle:
        svc = self.svc.__enter__()
        self.status_pub = svc.publisher(keys.VEHICLE_STATUS)
        self.text_pub = svc.publisher(keys.STATUSTEXT)
        self.est_pub = svc.publisher(keys.ESTIMATOR_STATE)
        svc.subscribe(keys.ATTITUDE_SETPOINT, self._on_setpoint)
        svc.subscribe(keys.CONTROLLER_STATUS, self.statuses)
        svc.queryable(keys.VEHICLE_COMMAND, self._on_command)
        self.threads = [threading.Thread(target=self._loop, daemon=True)]
        for t in self.threads:
            t.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        for t in self.threads:
            t.join(3)
        self.svc.__exit__(None, None, None)

    def _on_setpoint(self, sp) -> None:
        with self.lock:
            now = time.monotonic()
            self.setpoint_times.append(now)
            good = (sp.thrust is not None and math.isfinite(sp.thrust) and 0.0 <= sp.thrust <= 0.8
                    and all(math.isfinite(q) for q in sp.q_wxyz)
                    and abs(math.fsum(q * q for q in sp.q_wxyz) - 1.0) < 1e-6)
            if not good:
                self.bad_setpoints.append(sp)
                return
            self.sample_times.append((sp.sample_t_us, self.armed and self.nav == "OFFBOARD"))
            self.setpoint(sp.thrust, now)

    def assert_setpoints_valid(self) -> None:
        with self.lock:
            assert self.setpoint_times, "no setpoint received"
            assert self.bad_setpoints == []

    def _on_command(self, req) -> VehicleCommandResult:
        with self.lock:
            self.commands.append((time.monotonic(), req.command, req.mode))
            verdict = self.command(req.command, req.mode, time.monotonic())
            if req.command == "disarm" and not verdict.ok:
                self.disarm_refusals.append(verdict.texts[0])
            texts = list(verdict.texts)
            ok, result = verdict.ok, verdict.result
        for t in texts:
            self.text_pub.put(StatusText(t_us=0, severity=4, severity_name="WARNING", text=t))
        return VehicleCommandResult(command=req.command, ok=ok, result=result,
                                    result_name=RESULT_NAMES[result],
                                    status_texts=texts, acks=[result])

    def _loop(self) -> None:
        dt = 0.004
        k = 0
        t0 = time.monotonic()
        hb_t = t0
        next_t = t0
        while not self.stop.is_set():
            next_t += dt
            k += 1
            with self.lock:
                now = time.monotonic()
                self.step(dt, now)
                if k % 250 == 0:
                    self.heartbeat()
                    hb_t = now
                z, vz = self.z, self.vz
                t_us = round((now - t0 + UPTIME0_S) * 1e6)
                status = VehicleStatus(t_us=t_us, link_up=True, armed=self.hb_armed,
                                       nav_state=NAV.get(self.hb_nav, 0), nav_state_name=self.hb_nav,
                                       landed_state=self.landed_state(),
                                       link=LinkStats(last_heartbeat_age_s=now - hb_t))
            if self.estimates_on:
                with self.lock:
                    self.estimate_t_us.add(t_us)
                self.est_pub.put(EstimatorState(
                    t_us=t_us, model="default", roll_rad=0.0, pitch_rad=0.0, yaw_rate_rad_s=0.0,
                    z_ned_m=z, vz_ned_m_s=vz, health=EstimatorHealth(initialised=True, healthy=True)))
            if k % 50 == 0:
                self.status_pub.put(status)
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                next_t = time.monotonic()

    def phases(self) -> list[str]:
        out: list[str] = []
        for s in self.statuses.snapshot():
            if not out or out[-1] != s.phase:
                out.append(s.phase)
        return out

    def last_status(self):
        items = self.statuses.snapshot()
        return items[-1] if items else None


def controller(base: int, *args: str) -> ServiceProcess:
    return ServiceProcess.module("services.controller", "--estimate-timeout-ms", "250", *args,
                                 env=stack_env(base))


def _in_flight(fv: FakeVehicle) -> None:
    wait_until(lambda: (s := fv.last_status()) is not None and s.phase == "MISSION" and -fv.z > 1.0, 60,
               "the vehicle in flight")


def test_help_and_bad_config_exit_codes():
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "services.controller", "--help"], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0
    for flag in ("--mission", "--takeoff-alt", "--steps", "--position-hold", "--stay", "--estimate-timeout-ms"):
        assert flag in out.stdout
    bad = subprocess.run([sys.executable, "-m", "services.controller", "--takeoff-alt", "500"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2
    assert "takeoff" in bad.stderr and "outside" in bad.stderr


def test_command_line_defaults_are_the_sequencers():
    from services.controller.config import build_parser, config_from_args

    seq = config_from_args(build_parser().parse_args([])).sequencer
    ref = SequencerConfig()
    for name in ("estimate_timeout_s", "stream_s", "heartbeat_lead_s", "idle_thrust"):
        assert getattr(seq, name) == pytest.approx(getattr(ref, name)), name
    seq = config_from_args(build_parser().parse_args(["--estimate-timeout-ms", "250", "--stream-s", "1",
                                                      "--heartbeat-lead-s", "0.25", "--idle-thrust", "0.08"])).sequencer
    assert (seq.estimate_timeout_s, seq.stream_s, seq.heartbeat_lead_s, seq.idle_thrust) == (0.25, 1.0, 0.25, 0.08)


@pytest.mark.timeout(120)
def test_flies_the_mission_through_refusals_and_exits_zero():
    base = free_port_base()
    with FakeVehicle(base, arm_refusals=2) as fv, \
            controller(base, "--takeoff-alt", "2", "--hold", "2", "--backoff-s", "0.3") as ctl:
        wait_until(lambda: not ctl.alive(), 90, "the controller to finish the mission")
        assert ctl.proc.returncode == 0, ctl.output()
        phases = fv.phases()
        for p in ("STREAM", "REQUEST_OFFBOARD", "ARM", "MISSION", "LAND", "DONE"):
            assert p in phases, (phases, ctl.output())
        assert phases.index("STREAM") < phases.index("REQUEST_OFFBOARD") < phases.index("ARM") \
            < phases.index("MISSION") < phases.index("LAND") < phases.index("DONE")
        reasons = [s.reason for s in fv.statuses.snapshot()]
        assert any(r.startswith("PX4 refused arming: Preflight Fail: heading estimate not stable; retry 2/8 in")
                   for r in reasons), reasons
        last = fv.last_status()
        assert last.done and last.success and last.phase == "DONE"
        cmds = [c[1] for c in fv.commands]
        assert cmds[:4] == ["set_mode", "arm", "arm", "arm"]
        # setpoints streamed before OFFBOARD was asked for (stream_s, min_stream_setpoints; less a
        # margin for delivery jitter), and kept coming through the flight
        cfg = SequencerConfig()
        t_mode = fv.commands[0][0]
        before = [t for t in fv.setpoint_times if t < t_mode]
        assert len(before) >= cfg.min_stream_setpoints and t_mode - before[0] >= cfg.stream_s - 0.05
        assert "PX4 refused arming" in ctl.output()
        fv.assert_setpoints_valid()
        # landed the way PX4 accepts: one disarm, taken at once (the thrust was cut on the ground)
        assert cmds[4:] == ["disarm"] and fv.disarm_refusals == []
        # flight setpoints carry the PX4 time of the estimate they answer; the idle stream 0
        with fv.lock:
            samples, published = list(fv.sample_times), set(fv.estimate_t_us)
        flight = [t for t, flying in samples if flying and t]
        assert len(flight) > 500 and set(flight) <= published
        assert samples[0][0] == 0 and all(t == 0 for t, flying in samples if not flying)


@pytest.mark.timeout(120)
def test_estimator_lost_in_flight_commands_land_and_exits_nonzero():
    base = free_port_base()
    with FakeVehicle(base) as fv, controller(base, "--takeoff-alt", "2", "--hold", "60") as ctl:
        wait_until(lambda: (s := fv.last_status()) is not None and s.phase == "MISSION" and -fv.z > 1.0, 60,
                   "the vehicle in flight")
        fv.estimates_on = False
        t_off = time.monotonic()
        wait_until(lambda: not ctl.alive(), 30, "the controller to exit")
        assert ctl.proc.returncode == 3, ctl.output()
        lands = [t for t, c, _ in fv.commands if c == "land"]
        assert len(lands) == 1
        assert lands[0] - t_off < 5.0
        last = fv.last_status()
        assert last.phase == "FAILSAFE" and last.done and not last.success
        assert "estimate stale" in last.reason and "PX4 accepted LAND" in last.reason
        with fv.lock:
            late = [t for t in fv.setpoint_times if t > t_off + 0.3]
        assert late == []
        assert fv.nav == "AUTO_LAND"
        fv.assert_setpoints_valid()


@pytest.mark.timeout(120)
def test_leaving_offboard_stops_commanding_and_never_reenters():
    base = free_port_base()
    with FakeVehicle(base) as fv, controller(base, "--takeoff-alt", "2", "--hold", "60", "--stay") as ctl:
        wait_until(lambda: (s := fv.last_status()) is not None and s.phase == "MISSION" and -fv.z > 1.0, 60,
                   "the vehicle in flight")
        with fv.lock:
            fv.nav = "AUTO_LOITER"  # the pilot switched to Hold
            n_cmds = len(fv.commands)
        wait_until(lambda: (s := fv.last_status()) is not None and s.phase == "ABORTED", 10, "ABORTED")
        t_abort = time.monotonic()
        time.sleep(3.0)  # --stay: the process keeps running and must stay out
        assert ctl.alive()
        with fv.lock:
            assert len(fv.commands) == n_cmds
            assert [t for t in fv.setpoint_times if t > t_abort + 0.3] == []
        last = fv.last_status()
        assert "vehicle left OFFBOARD by itself: now AUTO_LOITER" in last.reason
        assert ctl.stop() == 3
        fv.assert_setpoints_valid()


@pytest.mark.timeout(120)
def test_sigterm_in_flight_commands_land():
    base = free_port_base()
    with FakeVehicle(base) as fv, controller(base, "--takeoff-alt", "2", "--hold", "60") as ctl:
        _in_flight(fv)
        ctl.signal(signal.SIGTERM)
        t_sig = time.monotonic()
        wait_until(lambda: not ctl.alive(), 20, "the controller to exit")
        assert time.monotonic() - t_sig < 5.0  # done once PX4 is seen landing (it lands by itself)
        assert ctl.proc.returncode == 3
        assert [c for _, c, _ in fv.commands][-1] == "land"
        assert fv.last_status().reason.startswith("controller stopping (SIGTERM) while armed; PX4 accepted LAND and "
                                                  "lands by itself (mode AUTO_LAND)")
        assert fv.nav == "AUTO_LAND"
        fv.assert_setpoints_valid()


@pytest.mark.timeout(120)
def test_sigterm_in_flight_retries_a_refused_land_until_px4_takes_it():
    # PX4 refuses LAND twice: the controller keeps running after SIGTERM, retries with backoff,
    # waits until the status shows AUTO_LAND, then exits (well within a 10 s grace period)
    base = free_port_base()
    with FakeVehicle(base, land_refusals=2) as fv, controller(base, "--takeoff-alt", "2", "--hold", "60") as ctl:
        _in_flight(fv)
        ctl.signal(signal.SIGTERM)
        t_sig = time.monotonic()
        wait_until(lambda: not ctl.alive(), 20, "the controller to exit")
        assert time.monotonic() - t_sig < 10.0
        assert ctl.proc.returncode == 3, ctl.output()
        lands = [c for _, c, _ in fv.commands if c == "land"]
        assert len(lands) == 3, ctl.output()
        assert fv.nav == "AUTO_LAND"
        assert "PX4 accepted LAND and lands by itself (mode AUTO_LAND)" in fv.last_status().reason
        assert "PX4 refused landing: Landing denied: busy; retry 2/8 in 1 s" in ctl.output()


@pytest.mark.timeout(120)
def test_sigterm_in_failsafe_between_land_retries_still_lands():
    # the estimator dies (FAILSAFE), PX4 refuses the first LAND, SIGTERM comes while the controller
    # waits to retry: it must still retry and see PX4 take LAND before it exits
    base = free_port_base()
    with FakeVehicle(base, land_refusals=1) as fv, \
            controller(base, "--takeoff-alt", "2", "--hold", "60", "--backoff-s", "2") as ctl:
        _in_flight(fv)
        fv.estimates_on = False
        wait_until(lambda: any(c == "land" for _, c, _ in fv.commands), 10, "the first LAND")
        wait_until(lambda: (s := fv.last_status()) is not None and s.retry == 1, 10, "the LAND refusal")
        ctl.signal(signal.SIGTERM)
        t_sig = time.monotonic()
        wait_until(lambda: not ctl.alive(), 20, "the controller to exit")
        assert time.monotonic() - t_sig < 10.0
        assert ctl.proc.returncode == 3
        assert [c for _, c, _ in fv.commands].count("land") == 2, ctl.output()
        assert fv.nav == "AUTO_LAND"
        last = fv.last_status()
        assert last.phase == "FAILSAFE" and last.reason.startswith("estimate stale")
        assert "PX4 accepted LAND and lands by itself (mode AUTO_LAND)" in last.reason


@pytest.mark.timeout(60)
def test_no_bridge_waits_for_link_then_times_out_with_the_reason():
    base = free_port_base()
    with controller(base, "--start-timeout-s", "3") as ctl, client(base) as c:
        got = Collector()
        c.subscribe(keys.CONTROLLER_STATUS, got)
        wait_until(lambda: not ctl.alive(), 30, "the controller to give up")
        assert ctl.proc.returncode == 3
        assert "not ready after 3 s: waiting for the bridge's vehicle status" in ctl.output()
        assert any(s.phase == "WAIT_LINK" for s in got.snapshot())


@pytest.mark.timeout(120)
def test_python_api_run_mission_returns_the_result():
    from services.controller.app import run_mission
    from services.controller.mission import simple_mission
    from services.runtime import build_config

    base = free_port_base()
    with FakeVehicle(base) as fv:
        runtime = build_config("controller", env=stack_env(base))
        out: dict = {}
        seen: list = []

        def fly() -> None:
            out["result"] = run_mission(simple_mission(takeoff_m=1.5, hold_s=1.0), runtime,
                                        SequencerConfig(estimate_timeout_s=0.25), on_status=seen.append)

        t = threading.Thread(target=fly)
        t.start()
        t.join(100)
        assert not t.is_alive()
        res = out["result"]
        assert res.success and res.phase == "DONE" and res.steps_completed == res.steps_total == 3
        # the stream (stream_s) came first, then OFFBOARD and arming, confirmed on the fake's 1 Hz heartbeat
        assert res.first_setpoint_to_armed_s is not None and res.first_setpoint_to_armed_s >= SequencerConfig().stream_s
        assert [p for _, p, _ in res.timeline][-1] == "DONE"
        assert seen and seen[-1].done
        assert [c[1] for c in fv.commands][:2] == ["set_mode", "arm"]
        fv.assert_setpoints_valid()
