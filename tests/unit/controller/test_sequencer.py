"""The offboard sequencer against a scripted PX4 (pure: events in, actions out, no clock).

``ScriptedPX4`` plays the bridge + PX4: it publishes VehicleStatus at 5 Hz with the mode and
armed bit changing only on PX4's 1 Hz heartbeat, answers command requests after a delay with
scripted results and status texts, and moves a point mass with the thrust the sequencer sends
while armed in OFFBOARD. The estimator is a scripted stream of EstimatorState at 250 Hz.

Its land detector is PX4's on the point that matters for landing (MulticopterLandDetector.cpp):
the vehicle is "landed" only on the ground, without vertical motion AND with the thrust PX4
applies at most ``LAND_THRUST_MAX`` (MPC_MANTHR_MIN + 0.01), for ``land_detect_s``; disarmed it is
landed (wherever it is) after the landed hysteresis. A disarm is refused ("Disarming denied: not
landed") unless landed, and PX4 disarms by itself ``auto_disarm_s`` after it concluded landed,
once it has taken off (COM_DISARM_LAND).
"""

from __future__ import annotations

import itertools
import math
import random
from collections.abc import Callable
from dataclasses import dataclass, field

import pytest

from harness.vehicle_model import LAND_THRUST_MAX, VehicleModel
from schemas.messages import (
    EstimatorHealth,
    EstimatorState,
    LinkStats,
    LocalPosition,
    SetpointSourceStats,
    VehicleCommandResult,
    VehicleStatus,
)
from services.controller.actions import PublishStatus, SendCommand, SendSetpoint
from services.controller.altitude import AltitudeGains
from services.controller.mission import Mission, simple_mission
from services.controller.sequencer import Phase, Sequencer
from services.controller.sequencer_config import SequencerConfig
from services.controller.vehicle_view import describe_refusal

NAV = {"OFFBOARD": 14, "AUTO_LOITER": 4, "AUTO_LAND": 18, "AUTO_RTL": 5, "POSCTL": 2}


DISARMED_LANDED_S = 0.33  # disarmed is landed, after the landed hysteresis (LNDMC_TRIG_TIME / 3)


ON_GROUND, IN_AIR = 1, 2


@dataclass
class Reply:
    ok: bool
    result: int = 0
    texts: list[str] = field(default_factory=list)
    delay_s: float = 0.05
    apply: bool = True  # whether PX4 really does it
    none: bool = False  # no reply at all (query error)


class ScriptedPX4(VehicleModel):
    """The shared PX4 model (harness/vehicle_model.py) driving a Sequencer in sim time, each of
    its commands answered by a scripted Reply (default: accepted)."""

    def __init__(self, seq: Sequencer, replies: dict[str, list[Reply]] | None = None,
                 heartbeat_s: float = 1.0, hover: float = 0.49, auto_disarm_s: float | None = 2.0,
                 uptime0_s: float = 30.0, heartbeat_age: bool = False, land_detect_s: float = 0.0,
                 prearm_after_s: float | None = None) -> None:
        super().__init__(hover=hover, land_detect_s=land_detect_s, auto_disarm_s=auto_disarm_s,
                         disarmed_landed_s=DISARMED_LANDED_S)
        self.seq = seq
        self.t = 0.0
        self.replies = {k: list(v) for k, v in (replies or {}).items()}
        self.heartbeat_s = heartbeat_s
        self.hb_t = 0.0
        self.uptime0 = uptime0_s  # PX4 was booted this long before the test's t = 0
        self.clock_paused_s = 0.0  # PX4's clock stood still this long in total (PX4 SITL stalls)
        self.prearm_after_s = prearm_after_s  # SYS_STATUS pre-arm bit: None = not reported
        self.heartbeat_age = heartbeat_age  # report LinkStats.last_heartbeat_age_s as the bridge does
        self.link_up = True
        self.status_enabled = True
        self.estimator_alive = True
        self.estimate_healthy = True
        self.alt_resets = 0  # the estimator's count of altimeter resets (PX4 recalibrating its barometer)
        # (z, vz) the estimator reports instead of the truth (an estimator error); None: the truth
        self.estimate_override: Callable[[ScriptedPX4], tuple[float, float] | None] | None = None
        self.failsafe = False
        self.pending: list[tuple[float, SendCommand, Reply]] = []
        self.setpoints: list[tuple[float, SendSetpoint]] = []
        self.setpoint_phases: list[Phase] = []  # the sequencer's phase when each setpoint was sent
        self.estimate_t_us: list[tuple[float, int]] = []  # (t, t_us) of every estimate given
        self.commands: list[tuple[float, str, str | None]] = []
        self.statuses = []
        self.heartbeats: list[float] = []
        self.phases: list[Phase] = [seq.phase]
        self.hooks: list[tuple[Callable[[ScriptedPX4], bool], Callable[[ScriptedPX4], None]]] = []
        self._k = 0
        # the bridge's gate as the status reports it: None, no per-source report (an older bridge);
        # else what becomes of the sequencer's setpoints: "forwarded", "refused" (for sp_reason)
        # or "unheard" (the mesh does not deliver them), and who holds the vehicle
        self.gate: str | None = None
        self.sp_reason = "stale"
        self.sp_holder: str | None = None  # None: whoever was forwarded last
        self.sp_counts = [0, 0]  # forwarded, refused

    # the sequencer's actions
    def _take(self, actions):
        for a in actions:
            if isinstance(a, SendSetpoint):
                self.setpoints.append((self.t, a))
                self.setpoint_phases.append(self.seq.phase)
                if self.gate == "refused":
                    self.sp_counts[1] += 1
                if self.gate in ("refused", "unheard"):
                    continue  # it never reaches PX4
                self.sp_counts[0] += 1
                self.setpoint(a.thrust, self.t)
            elif isinstance(a, SendCommand):
                self.commands.append((self.t, a.request.command, a.request.mode))
                queue = self.replies.get(a.request.command, [])
                reply = queue.pop(0) if queue else Reply(ok=True)
                self.pending.append((self.t + reply.delay_s, a, reply))
            elif isinstance(a, PublishStatus):
                self.statuses.append((self.t, a.status))
        if self.seq.phase is not self.phases[-1]:
            self.phases.append(self.seq.phase)

    def _answer(self, a: SendCommand, r: Reply):
        req = a.request
        if r.none:
            self._take(self.seq.on_command_result(a.token, None, "no reply within 5.0 s", self.t))
            return
        if req.command == "disarm" and self.landed_state() != ON_GROUND and r.ok:
            r = Reply(ok=False, result=1, texts=["Disarming denied: not landed"])
        if r.ok and r.apply:
            if req.command == "set_mode":
                self.nav = req.mode
            elif req.command == "arm":
                self.set_armed(True)
            elif req.command == "disarm":
                self.set_armed(False)
            elif req.command == "land":
                self.nav = "AUTO_LAND"
        res = VehicleCommandResult(command=req.command, ok=r.ok, result=r.result,
                                   result_name={0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED",
                                                4: "FAILED", -1: "NONE"}.get(r.result, "?"),
                                   status_texts=list(r.texts))
        for text in r.texts:
            self._take(self.seq.on_text(text, self.t))
        self._take(self.seq.on_command_result(a.token, res, "", self.t))

    def px4_us(self) -> int:
        return round((self.t + self.uptime0 - self.clock_paused_s) * 1e6)

    def status(self) -> VehicleStatus:
        link = LinkStats(last_heartbeat_age_s=self.t - self.hb_t if self.heartbeat_age else math.inf)
        st = VehicleStatus(link_up=self.link_up, armed=self.hb_armed, nav_state=NAV.get(self.hb_nav, 0),
                           nav_state_name=self.hb_nav, landed_state=self.landed_state(), failsafe=self.failsafe,
                           link=link,
                           prearm_ok=None if self.prearm_after_s is None else self.t >= self.prearm_after_s)
        if self.gate is not None:
            fwd, rej = self.sp_counts
            st.setpoint_sources = [] if fwd + rej == 0 else [SetpointSourceStats(
                source=self.seq.source, forwarded=fwd, rejected=rej, arrival_age_ms=180.0 if rej else 0.4,
                last_rejection=self.sp_reason if rej else "", last_rx_age_s=self.t - self.setpoints[-1][0])]
            holder = self.sp_holder if self.sp_holder is not None else (self.seq.source if fwd else "")
            st.setpoint_holder = holder
        return st

    def estimate(self) -> EstimatorState:
        zv = self.estimate_override(self) if self.estimate_override is not None else None
        z, vz = zv if zv is not None else (self.z, self.vz)
        return EstimatorState(t_us=self.px4_us(), model="default", roll_rad=0.0, pitch_rad=0.0,
                              yaw_rate_rad_s=0.0, z_ned_m=z, vz_ned_m_s=vz,
                              health=EstimatorHealth(initialised=True, healthy=self.estimate_healthy,
                                                     reason="" if self.estimate_healthy else "alt timeout",
                                                     alt_resets=self.alt_resets))

    def run(self, seconds: float, until: Callable[[ScriptedPX4], bool] | None = None, dt: float = 0.004) -> None:
        end = self.t + seconds
        while self.t < end - 1e-9:
            self.t = round(self.t + dt, 9)
            self._k += 1
            self.step(dt, self.t)
            if self._k % round(self.heartbeat_s / dt) == 0:
                self.heartbeat()
                self.hb_t = self.t
                self.heartbeats.append(self.t)
            for due, a, r in list(self.pending):
                if due <= self.t:
                    self.pending.remove((due, a, r))
                    self._answer(a, r)
            if self.estimator_alive:
                est = self.estimate()
                self.estimate_t_us.append((self.t, est.t_us))
                self._take(self.seq.on_estimate(est, self.t))
            if self._k % 10 == 0:
                self._take(self.seq.on_local_position(
                    LocalPosition(t_us=self.px4_us(), x_ned_m=0.0, y_ned_m=0.0, z_ned_m=self.z,
                                  vx_ned_m_s=0.0, vy_ned_m_s=0.0, vz_ned_m_s=self.vz), self.t))
            if self._k % 50 == 0 and self.status_enabled:
                self._take(self.seq.on_status(self.status(), self.t))
            if self._k % 5 == 0:
                self._take(self.seq.tick(self.t))
            for cond, fn in list(self.hooks):
                if cond(self):
                    self.hooks.remove((cond, fn))
                    fn(self)
            if until is not None and until(self):
                return
            if self.seq.done and until is None:
                return

    def phase_path(self) -> list[Phase]:
        out: list[Phase] = []
        for _t, p, _r in self.seq.timeline:
            if not out or out[-1] != p:
                out.append(Phase(p))
        return out

    def reasons(self) -> list[str]:
        return [r for (_t, _p, r) in self.seq.timeline]

    def phase_entries(self, phase: Phase) -> list[float]:
        """When the sequencer entered ``phase`` (every time)."""
        out, prev = [], None
        for t, p, _r in self.seq.timeline:
            if p == phase.value and prev != p:
                out.append(t)
            prev = p
        return out


def quick_mission(**kw) -> Mission:
    return simple_mission(takeoff_m=kw.pop("takeoff_m", 2.0), hold_s=kw.pop("hold_s", 2.0), **kw)


def make(replies=None, mission=None, px4: dict | None = None, gains: AltitudeGains | None = None,
         **cfg) -> ScriptedPX4:
    seq = Sequencer(mission or quick_mission(), SequencerConfig(**cfg), gains, source="controller@test")
    return ScriptedPX4(seq, replies, **(px4 or {}))


def _ground_contact_and_landed_times(px4: ScriptedPX4) -> dict:
    """Record, during LAND, when the vehicle touched the ground and when PX4 first said landed, and the
    sequencer's phase then."""
    seen: dict = {}

    def watch(p: ScriptedPX4) -> bool:
        if p.seq.phase in (Phase.LAND, Phase.DISARM):
            if "contact" not in seen and p.z >= 0.0:
                seen["contact"] = p.t
            if "contact" in seen and "landed" not in seen and p.landed_state() == 1:
                seen["landed"] = p.t
                seen["phase_at_landed"] = p.seq.phase
        return False

    px4.hooks.append((watch, lambda p: None))
    return seen


def _in_flight(px4: ScriptedPX4) -> None:
    px4.run(60.0, until=lambda p: p.seq.phase is Phase.MISSION and -p.z > 1.5)
    assert px4.seq.phase is Phase.MISSION


def _px4_landing_seen(px4: ScriptedPX4, how: str = "PX4 accepted LAND and lands by itself (mode AUTO_LAND)"):
    """When the FAILSAFE saw PX4 landing by itself (after which it commands nothing more; it may
    watch PX4 land until it disarms before it is done), or None."""
    return next((t for t, p, r in px4.seq.timeline if p == "FAILSAFE" and how in r), None)


def _est(t_us: int, z: float = -1.0) -> EstimatorState:
    return EstimatorState(t_us=t_us, model="default", roll_rad=0.0, pitch_rad=0.0, yaw_rate_rad_s=0.0, z_ned_m=z,
                          vz_ned_m_s=0.0, health=EstimatorHealth(initialised=True, healthy=True))


def _stop_when(px4: ScriptedPX4, cond: Callable[[ScriptedPX4], bool], reason: str = "SIGTERM") -> None:
    px4.hooks.append((cond, lambda p: p._take(p.seq.stop(p.t, reason))))


def test_happy_path_visits_every_phase_in_order_and_lands():
    px4 = make()
    px4.run(80.0)
    assert px4.seq.done and px4.seq.success, px4.reasons()
    assert px4.phase_path() == [Phase.WAIT_LINK, Phase.WAIT_ESTIMATE, Phase.STREAM, Phase.REQUEST_OFFBOARD, Phase.ARM,
                          Phase.MISSION, Phase.LAND, Phase.DISARM, Phase.DONE]
    assert [c[1] for c in px4.commands] == ["set_mode", "arm", "disarm"]
    assert px4.commands[0][2] == "OFFBOARD"
    res = px4.seq.result()
    assert res.success and res.phase == "DONE" and res.steps_completed == res.steps_total
    assert "complete" in res.reason
    assert px4.z == 0.0 and not px4.armed


def test_take_off_waits_for_the_altimeter_to_settle_after_a_barometer_recalibration():
    # PX4 recalibrates its barometer (the estimator counts an altimeter reset) just as the vehicle
    # arms: the take-off waits alt_settle_s, idling armed on the ground, then the mission flies
    # (5 Hz heartbeats: PX4's confirmation of the arming does not hide the wait)
    px4 = make(px4={"heartbeat_s": 0.2})
    bumped = {}

    def recalibrate(p):
        p.alt_resets += 1
        bumped["t"] = p.t

    px4.hooks.append((lambda p: p.seq.phase is Phase.ARM and p.armed, recalibrate))  # just accepted
    px4.run(80.0)
    assert px4.seq.done and px4.seq.success, px4.reasons()
    takeoff = px4.phase_entries(Phase.MISSION)[0]
    settle = px4.seq.cfg.alt_settle_s
    assert bumped["t"] + settle <= takeoff <= bumped["t"] + settle + 0.1, (bumped, takeoff)
    assert any("once the altimeter has settled" in r for r in px4.reasons()), px4.reasons()
    # idle while waiting: no setpoint above the idle thrust before the take-off
    assert max(a.thrust for t, a in px4.setpoints if t < takeoff) <= px4.seq.cfg.idle_thrust
    # without a reset the take-off follows the arming at once
    plain = make(px4={"heartbeat_s": 0.2})
    plain.run(80.0)
    assert plain.phase_entries(Phase.MISSION)[0] - plain.phase_entries(Phase.ARM)[0] < 0.5


def test_px4_disarming_by_itself_after_touchdown_completes_the_landing():
    # our disarm request gets no answer (the bridge's query is lost), but PX4's auto-disarm
    # (COM_DISARM_LAND, 2 s after its land detector concluded) disarms the vehicle: the status
    # shows it disarmed on the ground and the landing is complete without a disarm answer
    px4 = make(replies={"disarm": [Reply(ok=True, delay_s=1e9)]}, px4={"land_detect_s": 1.0, "auto_disarm_s": 2.0})
    px4.run(80.0)
    assert px4.seq.success, px4.reasons()
    assert px4.seq.phase is Phase.DONE and not px4.armed
    assert [c[1] for c in px4.commands] == ["set_mode", "arm", "disarm"]
    assert px4.pending  # the disarm was never answered
    assert px4.seq.reason.endswith("complete: landed and disarmed")


@pytest.mark.parametrize("cfg", [{}, {"stream_s": 1.0, "min_stream_setpoints": 20}], ids=["defaults", "1s-20"])
def test_offboard_requested_only_after_streaming_for_the_configured_time(cfg):
    px4 = make(**cfg)
    c = px4.seq.cfg
    px4.run(20.0, until=lambda p: any(c[1] == "set_mode" for c in p.commands))
    t_mode = px4.commands[0][0]
    before = [t for t, _ in px4.setpoints if t <= t_mode]
    assert len(before) >= c.min_stream_setpoints
    assert t_mode - before[0] >= c.stream_s - 1e-9
    # all of those were idle: level, idle thrust (low enough for PX4's land detector to keep the
    # vehicle landed once armed), and they kept coming at >= 50 Hz
    assert c.idle_thrust <= LAND_THRUST_MAX
    assert all(sp.thrust == pytest.approx(c.idle_thrust) and sp.q_wxyz == pytest.approx((1, 0, 0, 0))
               for t, sp in px4.setpoints)
    gaps = [b - a for a, b in itertools.pairwise(before)]
    assert max(gaps) <= 0.02 + 1e-6


def test_waits_for_px4_to_finish_booting_before_streaming():
    px4 = make(px4={"uptime0_s": 0.0})  # controller and PX4 start together
    px4.run(30.0, until=lambda p: p.seq.phase is Phase.ARM)
    assert px4.setpoints[0][0] >= 5.5
    assert any(r.startswith("waiting for PX4 to finish booting (up 0.") for r in px4.reasons())
    # and the reason was published once, not on every estimate
    assert len([r for r in px4.reasons() if "finish booting" in r]) == 1
    px4.run(60.0)
    assert px4.seq.success


def test_waits_for_px4_prearm_checks_when_px4_reports_them():
    # PX4 booted long ago (no uptime wait) but its pre-arm checks pass only at t = 8 s.
    px4 = make(px4={"prearm_after_s": 8.0})
    px4.run(30.0, until=lambda p: p.seq.phase is Phase.ARM)
    assert px4.setpoints[0][0] >= 8.0
    assert "waiting for PX4's pre-arm checks to pass (SYS_STATUS: not ready to arm)" in px4.reasons()
    px4.run(60.0)
    assert px4.seq.success


def test_prearm_failing_for_long_tries_anyway_to_get_px4s_reason():
    # PX4 keeps reporting its checks failing: after prearm_wait_max_s the controller streams
    # and asks anyway, so the refusal (and its reason text) tells the user what is wrong.
    px4 = make(px4={"prearm_after_s": 1e9}, prearm_wait_max_s=3.0)
    px4.run(20.0, until=lambda p: p.seq.phase is Phase.ARM)
    assert 3.0 <= px4.setpoints[0][0] < 4.5


def test_prearm_report_replaces_the_uptime_guess():
    # PX4 just booted but reports its checks passing at 1 s: no 5.5 s uptime wait.
    px4 = make(px4={"uptime0_s": 0.0, "prearm_after_s": 1.0})
    px4.run(30.0, until=lambda p: p.seq.phase is Phase.ARM)
    assert 1.0 <= px4.setpoints[0][0] < 3.0
    assert not any("finish booting" in r for r in px4.reasons())


def test_stream_timed_so_offboard_is_requested_just_before_a_heartbeat():
    # for a bridge that confirms modes on PX4's 1 Hz heartbeats only (off by default: ours asks
    # PX4 for a heartbeat after each command)
    px4 = make(px4={"heartbeat_age": True}, heartbeat_lead_s=0.25)
    stream_s = px4.seq.cfg.stream_s
    px4.run(30.0, until=lambda p: p.seq.phase is Phase.MISSION)
    t_mode = next(t for t, c, _ in px4.commands if c == "set_mode")
    next_hb = min(h for h in px4.heartbeats if h > t_mode)
    assert next_hb - t_mode == pytest.approx(0.25, abs=0.025)
    t_first = px4.setpoints[0][0]
    assert t_mode - t_first == pytest.approx(stream_s, abs=0.025)
    # armed (status, i.e. heartbeat) 1 s after that heartbeat
    armed_seen = next(t for t, st in px4.statuses if st.armed)
    assert armed_seen - t_first < stream_s + 0.25 + 1.0 + 0.25
    assert any("timing the stream" in r for r in px4.reasons())


def test_without_heartbeat_alignment_the_wait_can_be_a_second_longer():
    # the same, alignment off: the mode waits for whatever heartbeat comes next
    px4 = make(px4={"heartbeat_age": True}, heartbeat_lead_s=0.0)
    px4.run(30.0, until=lambda p: p.seq.phase is Phase.MISSION)
    t_mode = next(t for t, c, _ in px4.commands if c == "set_mode")
    next_hb = min(h for h in px4.heartbeats if h > t_mode)
    assert next_hb - t_mode > 0.3
    assert not any("timing the stream" in r for r in px4.reasons())


def test_arming_is_sent_only_after_offboard_shows_in_the_status():
    px4 = make()
    px4.run(20.0, until=lambda p: any(c[1] == "arm" for c in p.commands))
    t_arm = next(t for t, c, _ in px4.commands if c == "arm")
    # the heartbeat that showed OFFBOARD came before the arm request
    offboard_seen = [t for t, st in px4.statuses if st.nav_state_name == "OFFBOARD"]
    assert offboard_seen and offboard_seen[0] <= t_arm


def test_setpoints_always_finite_unit_quaternion_and_within_thrust_limits():
    px4 = make(mission=simple_mission(takeoff_m=3.0, hold_s=2.0, steps_m=[1.0, 4.0], step_hold_s=1.0,
                                      position_hold=True))
    px4.run(120.0)
    assert px4.seq.success, px4.reasons()
    assert len(px4.setpoints) > 1000
    for _, sp in px4.setpoints:
        assert math.isfinite(sp.thrust) and 0.0 <= sp.thrust <= 0.8
        assert math.fsum(q * q for q in sp.q_wxyz) == pytest.approx(1.0)


def test_ground_contact_cuts_the_thrust_so_that_px4_says_landed_then_one_disarm():
    # PX4's land detector needs 1 s on the ground at thrust <= 0.09: with the descent thrust still
    # on it never concludes (and refuses to disarm). The controller detects the contact itself (no
    # vertical motion although the thrust is well below hover), ramps the thrust down to 0, and
    # disarms once PX4 says landed: once, never refused.
    px4 = make(px4={"land_detect_s": 1.0, "auto_disarm_s": None})
    seen = _ground_contact_and_landed_times(px4)
    px4.run(80.0)
    cfg = px4.seq.cfg
    assert px4.seq.success, px4.reasons()
    t_cut, reason = next((t, r) for t, p, r in px4.seq.timeline if p == "DISARM")
    assert reason.startswith(f"touchdown (no vertical motion for {cfg.still_s:g} s at thrust 0.")
    assert reason.endswith("); thrust down to 0 for PX4's land detector, then disarming")
    assert seen["contact"] + cfg.still_s <= t_cut < seen["landed"]
    assert seen["phase_at_landed"] is Phase.DISARM  # the cascade's descent thrust never let PX4 conclude
    # the thrust ramps down from the cascade's over thrust_cut_s, then stays at landed_thrust
    cut = [(t, sp.thrust) for (t, sp), ph in zip(px4.setpoints, px4.setpoint_phases, strict=True)
           if ph is Phase.DISARM]
    thrusts = [th for _, th in cut]
    assert thrusts[0] > 0.2 and thrusts == sorted(thrusts, reverse=True)
    assert all(th == cfg.landed_thrust for t, th in cut if t >= t_cut + cfg.thrust_cut_s)
    t_low = next(t for t, th in cut if th <= LAND_THRUST_MAX)
    assert t_low <= t_cut + cfg.thrust_cut_s
    assert seen["landed"] >= t_low + 1.0  # PX4 concluded only on the low thrust
    disarms = [t for t, c, _ in px4.commands if c == "disarm"]
    assert len(disarms) == 1 and disarms[0] >= seen["landed"]
    assert any(f"waiting up to {cfg.land_detect_wait_s:g} s for PX4's land detector" in r for r in px4.reasons())
    assert not any("Disarming denied" in r for r in px4.reasons())
    res = px4.seq.result()
    assert res.touchdown_vz_m_s is not None and 0.1 < res.touchdown_vz_m_s < 0.6  # the slow final descent


def test_a_false_contact_in_the_air_goes_back_to_land_and_still_lands():
    # the estimate shows the vehicle stopped at 1 m (an estimator error) while it still descends:
    # the controller takes that for ground contact and cuts the thrust; the estimate comes back
    # right after, showing the vehicle falling: it flies the descent again and lands
    px4 = make(px4={"land_detect_s": 0.5, "auto_disarm_s": None})
    frozen: dict = {}

    def stuck(p: ScriptedPX4):
        if p.seq.phase is Phase.LAND and -p.z < 1.0 and "until" not in frozen:
            frozen.setdefault("z", p.z)
        if "z" in frozen and "until" not in frozen and p.seq.phase is Phase.DISARM:
            frozen["cut_z"] = p.z
            frozen["until"] = p.t + 0.1  # the estimator recovers 0.1 s after the cut
        if "z" in frozen and p.t < frozen.get("until", math.inf):
            return frozen["z"], 0.0
        return None

    px4.estimate_override = stuck
    px4.run(80.0)
    assert px4.seq.success, px4.reasons()
    assert px4.phase_path()[-6:] == [Phase.MISSION, Phase.LAND, Phase.DISARM, Phase.LAND, Phase.DISARM, Phase.DONE]
    assert frozen["cut_z"] < -0.5  # the first cut happened in the air
    back = [r for r in px4.reasons() if "that was no touchdown" in r]
    assert len(back) == 1 and back[0].endswith("after the thrust cut: that was no touchdown; landing again under "
                                                "control")
    t_back, t_second = px4.phase_entries(Phase.LAND)[1], px4.phase_entries(Phase.DISARM)[1]
    flown = [sp.thrust for t, sp in px4.setpoints if t_back <= t < t_second]
    assert max(flown) > 0.4  # the cascade caught the fall
    assert px4.z == 0.0 and not px4.armed
    assert [c[1] for c in px4.commands].count("disarm") == 1
    assert not any("Disarming denied" in r for r in px4.reasons())


def test_px4_never_saying_landed_gets_a_bounded_number_of_disarm_attempts():
    # PX4's land detector never concludes: after land_detect_wait_s the controller tries to
    # disarm anyway, PX4 refuses each time, and after max_retries it gives up (still at the cut thrust)
    px4 = make(px4={"land_detect_s": 1e9, "auto_disarm_s": None}, max_retries=3)
    px4.run(80.0)
    cfg = px4.seq.cfg
    assert px4.seq.done and not px4.seq.success
    assert px4.seq.phase is Phase.ABORTED
    assert px4.seq.reason == ("gave up disarming after 3 retries: PX4 refused disarming: Disarming denied: "
                              "not landed")
    t_cut = px4.phase_entries(Phase.DISARM)[0]
    disarms = [t for t, c, _ in px4.commands if c == "disarm"]
    assert len(disarms) == cfg.max_retries + 1
    assert disarms[0] >= t_cut + cfg.land_detect_wait_s
    gaps = [round(b - a, 2) for a, b in itertools.pairwise(disarms)]
    assert gaps == pytest.approx([0.5 + 0.05, 1.0 + 0.05, 2.0 + 0.05], abs=0.03)  # backoff + PX4's answer
    assert any(f"waiting up to {cfg.land_detect_wait_s:g} s for PX4's land detector" in r for r in px4.reasons())
    # meanwhile nothing lifted the vehicle: the thrust stayed cut
    assert all(sp.thrust <= LAND_THRUST_MAX for (t, sp) in px4.setpoints if t >= t_cut + cfg.thrust_cut_s)
    assert px4.z == 0.0


def test_disarm_refused_while_px4_thinks_it_flies_is_retried():
    # PX4's land detector needs 4 s; the controller waits only 1 s, then disarms: refused until PX4
    # concludes, retried with backoff, the thrust kept cut meanwhile
    px4 = make(px4={"land_detect_s": 4.0, "auto_disarm_s": None}, land_detect_wait_s=1.0)
    seen = _ground_contact_and_landed_times(px4)
    px4.run(80.0)
    assert px4.seq.success, px4.reasons()
    assert any(r.startswith("PX4 refused disarming: Disarming denied: not landed; retry 1/8") for r in px4.reasons())
    disarms = [t for t, c, _ in px4.commands if c == "disarm"]
    assert len(disarms) >= 2
    assert all(t < seen["landed"] for t in disarms[:-1]) and disarms[-1] >= seen["landed"]
    t_cut = px4.phase_entries(Phase.DISARM)[0]
    assert all(sp.thrust <= LAND_THRUST_MAX for (t, sp) in px4.setpoints if t >= t_cut + px4.seq.cfg.thrust_cut_s)


def test_px4_reporting_landed_during_the_descent_is_a_touchdown_too():
    # a cascade allowed down to 0.05 thrust: on the ground its thrust sinks below 0.09 and PX4's
    # land detector concludes before the contact detection (made slow here) does
    px4 = make(px4={"land_detect_s": 0.5, "auto_disarm_s": None}, gains=AltitudeGains(thrust_min=0.05), still_s=30.0)
    px4.run(120.0)
    assert px4.seq.success, px4.reasons()
    reason = next(r for t, p, r in px4.seq.timeline if p == "DISARM")
    assert reason.startswith("touchdown (PX4 reports landed); thrust down to 0")
    assert [c[1] for c in px4.commands].count("disarm") == 1


def test_flight_setpoints_carry_the_px4_time_of_the_estimate_they_answer():
    px4 = make()
    px4.run(80.0)
    assert px4.seq.success
    est_t_us = dict(px4.estimate_t_us)  # our time -> the t_us of the estimate given then
    t_mission = px4.phase_entries(Phase.MISSION)[0]
    t_cut = px4.phase_entries(Phase.DISARM)[0]
    sent = list(zip(px4.setpoints, px4.setpoint_phases, strict=True))
    flight = [(t, sp) for (t, sp), _ in sent if t_mission < t < t_cut]
    assert len(flight) > 1000
    assert all(sp.sample_t_us == est_t_us[t] > 0 for t, sp in flight)
    # at a 250 Hz IMU every estimate of the flight is answered (max_setpoint_hz)
    assert len(flight) == sum(1 for t, _ in px4.estimate_t_us if t_mission < t < t_cut)
    idle = [sp for (t, sp), ph in sent if ph in (Phase.STREAM, Phase.REQUEST_OFFBOARD) or t > t_cut]
    assert len(idle) > 20 and all(sp.sample_t_us == 0 for sp in idle)


def test_a_1khz_imu_is_answered_at_max_setpoint_hz_each_setpoint_carrying_its_estimates_trace():
    """The control law runs on every estimate; setpoints go out at most at max_setpoint_hz (PX4
    flies attitude setpoints at its IMU integration rate), each with the trace of the estimate it
    answers (its IMU sample's receive and publish times, the estimate's publish time)."""
    px4 = make(max_setpoint_hz=250.0)
    plain = px4.estimate

    def traced() -> EstimatorState:
        e = plain()
        e.imu_rx_us, e.imu_pub_us, e.pub_us = e.t_us + 7, e.t_us + 9, e.t_us + 11
        return e

    px4.estimate = traced
    px4.run(40.0, dt=0.001)
    assert px4.seq.success
    t_mission, t_cut = px4.phase_entries(Phase.MISSION)[0], px4.phase_entries(Phase.DISARM)[0]
    flight = [sp for (t, sp), _ in zip(px4.setpoints, px4.setpoint_phases, strict=True) if t_mission < t < t_cut]
    gaps = [b.sample_t_us - a.sample_t_us for a, b in itertools.pairwise(flight)]
    # every 4th estimate of 1 kHz: 250 Hz (the grid's first slot may be taken half a period early)
    assert len(flight) > 500 and gaps.count(4000) >= len(gaps) - 1 and min(gaps) >= 2000
    assert all((sp.sample_rx_us, sp.sample_pub_us, sp.estimate_pub_us) ==
               (sp.sample_t_us + 7, sp.sample_t_us + 9, sp.sample_t_us + 11) for sp in flight)
    assert px4.seq.estimates_not_answered >= 2.9 * len(flight)  # the law ran on them; no setpoint


def test_stop_with_an_arm_in_flight_streams_landed_thrust_so_that_px4_accepts_the_disarm():
    # a user's idle thrust above 0.09 would keep PX4's land detector from concluding: once stopping,
    # the stream goes to landed_thrust, and the disarm of the arm that PX4 accepted meanwhile is taken
    px4 = make(replies={"arm": [Reply(ok=True, delay_s=1.0)]}, px4={"auto_disarm_s": None}, idle_thrust=0.2)
    stopped: list[float] = []

    def stop(p: ScriptedPX4) -> None:
        stopped.append(p.t)
        p._take(p.seq.stop(p.t, "SIGTERM"))

    px4.hooks.append((lambda p: any(c[1] == "arm" for c in p.commands), stop))
    px4.run(20.0)
    assert px4.seq.phase is Phase.ABORTED
    assert px4.seq.reason.endswith("PX4 accepted the arm command that was in flight: disarmed it again")
    before = [sp.thrust for t, sp in px4.setpoints if t < stopped[0]]
    after = [sp.thrust for t, sp in px4.setpoints if t > stopped[0]]
    assert before and set(before) == {0.2}
    assert after and set(after) == {px4.seq.cfg.landed_thrust}
    assert [c[1] for c in px4.commands] == ["set_mode", "arm", "disarm"]
    assert not any("Disarming denied" in r for r in px4.reasons())
    assert not px4.armed


def test_defaults_fit_what_px4_needs():
    c = SequencerConfig()
    assert c.idle_thrust <= LAND_THRUST_MAX and c.landed_thrust <= LAND_THRUST_MAX  # the land detector
    # above PX4 SITL's longest stream hole (0.23 s), below PX4's own offboard loss timeout (1 s)
    assert 0.23 < c.estimate_timeout_s < 1.0
    assert c.heartbeat_lead_s == 0.0  # the bridge asks PX4 for the confirming heartbeat itself
    # PX4 arms in OFFBOARD with no stream lead at all: a short one, of a few setpoints
    assert c.stream_s <= 0.5 and c.min_stream_setpoints * c.idle_period_s <= c.stream_s + 1e-9


@pytest.mark.parametrize(("kw", "needle"), [
    ({"landed_thrust": 0.1}, "landed_thrust 0.1 must be within [0, 0.09]"),
    ({"landed_thrust": -0.01}, "landed_thrust"),
    ({"contact_thrust_margin": 0.5}, "contact_thrust_margin must be within [0, 0.3]"),
    ({"contact_thrust_margin": float("nan")}, "contact_thrust_margin"),
    ({"thrust_cut_s": 0.0}, "thrust_cut_s must be > 0"),
    ({"fall_vz_m_s": -1.0}, "fall_vz_m_s must be > 0"),
    ({"still_s": float("inf")}, "still_s must be > 0"),
    ({"estimate_timeout_s": 0.0}, "estimate_timeout_s must be > 0"),
    ({"idle_thrust": 0.5}, "idle_thrust 0.5 must be within [0, 0.3]"),
])
def test_bad_landing_settings_are_clear_errors(kw, needle):
    with pytest.raises(ValueError) as e:
        SequencerConfig(**kw).validate()
    assert needle in str(e.value)


def test_mission_steps_are_flown_and_reported():
    px4 = make(mission=simple_mission(takeoff_m=2.0, hold_s=1.0, steps_m=[4.0], step_hold_s=1.0))
    max_alt = [0.0]
    px4.hooks.append((lambda p: (max_alt.__setitem__(0, max(max_alt[0], -p.z)) and False), lambda p: None))
    px4.run(80.0)
    assert px4.seq.success
    assert max_alt[0] == pytest.approx(4.0, abs=0.15)
    names = {st.mission_step_name for _, st in px4.statuses}
    assert {"takeoff 2 m", "hold 1 s", "altitude 4 m", "land"} <= names


def test_the_first_status_of_a_step_carries_that_steps_setpoint():
    px4 = make(mission=simple_mission(takeoff_m=2.0, hold_s=1.0, steps_m=[4.0], step_hold_s=1.0))
    px4.run(80.0)
    assert px4.seq.success
    first: dict[str, object] = {}
    for _, st in px4.statuses:
        first.setdefault(st.mission_step_name, st)
    # the vehicle took off from z = 0 (NED): 2 m up is z = -2, 4 m up z = -4
    assert first["takeoff 2 m"].z_setpoint_ned_m == pytest.approx(-2.0)
    assert first["hold 1 s"].z_setpoint_ned_m == pytest.approx(-2.0)
    assert first["altitude 4 m"].z_setpoint_ned_m == pytest.approx(-4.0)
    assert math.isnan(first["land"].z_setpoint_ned_m)


def test_arming_refusal_is_explained_and_retried_with_backoff():
    heading = "Preflight Fail: heading estimate not stable"
    px4 = make(replies={"arm": [Reply(ok=False, result=1, texts=[heading]),
                                Reply(ok=False, result=1, texts=[heading]),
                                Reply(ok=True)]}, max_retries=5, backoff_s=0.5)
    px4.run(80.0)
    reasons = px4.reasons()
    assert f"PX4 refused arming: {heading}; retry 1/5 in 0.5 s" in reasons
    assert f"PX4 refused arming: {heading}; retry 2/5 in 1 s" in reasons
    arms = [t for t, c, _ in px4.commands if c == "arm"]
    assert len(arms) == 3
    assert arms[1] - arms[0] == pytest.approx(0.5 + 0.05, abs=0.03)
    assert arms[2] - arms[1] == pytest.approx(1.0 + 0.05, abs=0.03)
    assert px4.seq.success
    # the retry shows in the published status
    assert any(st.retry == 2 and "heading" in st.reason for _, st in px4.statuses)


def test_refusal_without_reason_text_names_the_result_and_the_gcs_hint():
    px4 = make(replies={"arm": [Reply(ok=False, result=1)]})
    px4.run(30.0, until=lambda p: p.seq.retry == 1)
    assert "PX4 refused arming: TEMPORARILY_REJECTED" in px4.seq.reason
    assert "GCS" in px4.seq.reason


def test_statustext_received_meanwhile_counts_as_the_reason():
    # the reply carries no texts, but a STATUSTEXT arrived while the command was in flight
    px4 = make(replies={"set_mode": [Reply(ok=False, result=2, delay_s=0.2)]})
    px4.hooks.append((lambda p: any(c[1] == "set_mode" for c in p.commands),
                      lambda p: p._take(p.seq.on_text("Switching to Offboard is currently not available", p.t))))
    px4.run(30.0, until=lambda p: p.seq.retry == 1)
    assert px4.seq.reason.startswith("PX4 refused switching to OFFBOARD: Switching to Offboard is currently "
                                     "not available; retry 1/")


def test_retries_exhausted_aborts_with_the_last_reason_and_stops_streaming():
    px4 = make(replies={"arm": [Reply(ok=False, result=2, texts=["Arming denied: Resolve system health failures first"])
                                for _ in range(10)]}, max_retries=3)
    px4.run(60.0)
    assert px4.seq.done and not px4.seq.success
    assert px4.seq.phase is Phase.ABORTED
    assert px4.seq.reason == ("gave up arming after 3 retries: PX4 refused arming: Arming denied: Resolve system "
                              "health failures first")
    assert len([c for c in px4.commands if c[1] == "arm"]) == 4
    n = len(px4.setpoints)
    px4.run(2.0, until=lambda p: False)
    assert len(px4.setpoints) == n  # nothing more sent


def test_accepted_but_never_confirmed_mode_is_retried():
    px4 = make(replies={"set_mode": [Reply(ok=True, apply=False), Reply(ok=True)]}, confirm_timeout_s=2.5)
    px4.run(60.0)
    assert any("PX4 accepted OFFBOARD but the status still shows AUTO_LOITER after 2.5 s; retry 1/" in r
               for r in px4.reasons())
    assert len([c for c in px4.commands if c[1] == "set_mode"]) == 2
    assert px4.seq.success


def test_no_answer_from_the_bridge_is_explained():
    px4 = make(replies={"set_mode": [Reply(ok=False, none=True)]})
    px4.run(30.0, until=lambda p: p.seq.retry == 1)
    assert px4.seq.reason.startswith("no answer from the bridge for switching to OFFBOARD: no reply within 5.0 s;")


def test_a_command_whose_answer_never_comes_is_given_up_and_retried():
    px4 = make(replies={"set_mode": [Reply(ok=True, delay_s=1e9)]}, command_timeout_s=1.0, answer_grace_s=1.0)
    px4.run(60.0)
    assert any("no reply from the bridge's command query" in r for r in px4.reasons())
    assert px4.seq.success


def test_backoff_doubles_up_to_the_maximum():
    px4 = make(replies={"arm": [Reply(ok=False, result=1, delay_s=0.0) for _ in range(6)]},
               backoff_s=0.5, backoff_max_s=2.0, max_retries=6)
    px4.run(60.0, until=lambda p: len([c for c in p.commands if c[1] == "arm"]) == 7)
    arms = [t for t, c, _ in px4.commands if c == "arm"]
    gaps = [round(b - a, 2) for a, b in itertools.pairwise(arms)]
    assert gaps == pytest.approx([0.5, 1.0, 2.0, 2.0, 2.0, 2.0], abs=0.03)


def test_refusal_texts_prefer_the_relevant_line():
    res = VehicleCommandResult(command="arm", ok=False, result=1, result_name="TEMPORARILY_REJECTED",
                               status_texts=["Takeoff detected", "Arming denied: Resolve system health failures first"])
    assert describe_refusal("arm", res, "", []) == \
        "PX4 refused arming: Arming denied: Resolve system health failures first"
    res = VehicleCommandResult(command="arm", ok=False, result=-1, message="no COMMAND_ACK within 3.0 s")
    assert describe_refusal("arm", res, "", []) == "no acknowledgement from PX4 for arming: no COMMAND_ACK within 3.0 s"


def test_waits_for_link_then_for_a_healthy_estimate_and_sends_nothing_meanwhile():
    px4 = make()
    px4.status_enabled = False
    px4.run(3.0, until=lambda p: False)
    assert px4.seq.phase is Phase.WAIT_LINK
    assert px4.seq.reason == "waiting for the bridge's vehicle status"
    px4.status_enabled = True
    px4.link_up = False
    px4.run(1.0, until=lambda p: False)
    assert px4.seq.reason == "the bridge reports the MAVLink link to PX4 down"
    px4.link_up = True
    px4.estimate_healthy = False
    px4.run(1.0, until=lambda p: False)
    assert px4.seq.phase is Phase.WAIT_ESTIMATE
    assert px4.seq.reason == "waiting for the estimate: estimator unhealthy: alt timeout"
    assert px4.setpoints == [] and px4.commands == []
    px4.estimate_healthy = True
    px4.run(60.0)
    assert px4.seq.success


def test_start_timeout_aborts_with_what_was_missing():
    px4 = make(start_timeout_s=5.0)
    px4.estimator_alive = False
    px4.run(10.0)
    assert px4.seq.phase is Phase.ABORTED
    assert px4.seq.reason == "not ready after 5 s: waiting for the estimate: no estimate yet from the estimator"


def test_estimate_lost_before_arming_stops_streaming_and_waits_again():
    px4 = make(stream_s=5.0)  # a long stream: the estimate goes stale while streaming
    px4.run(20.0, until=lambda p: p.seq.phase is Phase.STREAM)
    px4.estimator_alive = False
    px4.run(px4.seq.cfg.estimate_timeout_s + 0.1, until=lambda p: False)
    assert px4.seq.phase is Phase.WAIT_ESTIMATE
    back = [(p, r) for _t, p, r in px4.seq.timeline if r.endswith("; stopped streaming before arming")]
    assert len(back) == 1
    assert back[0][0] == "WAIT_ESTIMATE" and back[0][1].startswith("estimate stale: last one 6")
    assert not [c for c in px4.commands if c[1] in ("set_mode", "arm")]
    n = len(px4.setpoints)
    px4.run(0.5, until=lambda p: False)
    assert len(px4.setpoints) == n
    px4.estimator_alive = True
    px4.run(60.0)
    assert px4.seq.success


def test_already_armed_vehicle_is_not_touched():
    px4 = make()
    px4.armed = px4.hb_armed = True
    px4.run(5.0)
    assert px4.seq.phase is Phase.ABORTED
    assert "already armed" in px4.seq.reason
    assert px4.commands == [] and px4.setpoints == []


def test_estimate_stale_in_flight_commands_land_and_stops_setpoints():
    px4 = make(mission=quick_mission(hold_s=30.0))
    timeout = px4.seq.cfg.estimate_timeout_s
    _in_flight(px4)
    t_kill = px4.t
    px4.estimator_alive = False
    px4.run(3.0, until=lambda p: False)
    assert px4.seq.phase is Phase.FAILSAFE
    lands = [t for t, c, _ in px4.commands if c == "land"]
    assert len(lands) == 1
    assert timeout <= lands[0] - t_kill <= timeout + 0.04  # stale + one tick
    # after the estimate stopped: only the ride-through's level setpoints at the hover thrust, on
    # the 50 Hz grid, until the LAND command; none after it
    hole = [(t, sp) for t, sp in px4.setpoints if t > t_kill + 0.01]
    assert all(t < lands[0] for t, _ in hole)
    ride = px4.seq.alt.hover_estimate()
    assert len(hole) >= 0.8 * (timeout - px4.seq.cfg.ride_through_after_s) / px4.seq.cfg.idle_period_s
    assert all(abs(sp.q_wxyz[1]) < 1e-9 and abs(sp.q_wxyz[2]) < 1e-9 and abs(sp.thrust - ride) < 0.02
               for _, sp in hole), hole[:3]
    assert px4.seq.ride_throughs == 1
    assert _px4_landing_seen(px4) is not None and px4.nav == "AUTO_LAND"
    px4.run(90.0)
    assert px4.seq.done and not px4.seq.success and px4.seq.phase is Phase.FAILSAFE
    assert px4.seq.reason.startswith(f"estimate stale: last one {round(timeout * 100)}")
    assert "PX4 accepted LAND and lands by itself (mode AUTO_LAND)" in px4.seq.reason
    # nothing more: no re-arm, no OFFBOARD
    px4.run(20.0, until=lambda p: False)
    assert [c[1] for c in px4.commands].count("land") == 1
    assert [c[1] for c in px4.commands].count("set_mode") == 1
    assert [c[1] for c in px4.commands].count("arm") == 1


@pytest.mark.parametrize("px4_clock", ["paused", "running"])
def test_a_half_second_hole_in_the_estimates_does_not_end_the_flight(px4_clock):
    # PX4 SITL's stream has holes of 100-230 ms (PX4's own clock paused meanwhile); 0.5 s is well
    # within the estimate timeout (and PX4's COM_OF_LOSS_T of 1 s): the mission goes on
    px4 = make(mission=quick_mission(hold_s=4.0))
    _in_flight(px4)
    px4.estimator_alive = False
    px4.run(0.5, until=lambda p: False)
    if px4_clock == "paused":
        px4.clock_paused_s += 0.5
    px4.estimator_alive = True
    px4.run(80.0)
    assert px4.seq.success, px4.reasons()
    assert Phase.FAILSAFE not in px4.phase_path()
    assert "land" not in [c[1] for c in px4.commands]
    assert not any("estimate stale" in r for r in px4.reasons())


def test_a_one_and_a_half_second_hole_in_the_estimates_ends_in_failsafe_land():
    px4 = make(mission=quick_mission(hold_s=30.0))
    _in_flight(px4)
    t_kill = px4.t
    px4.estimator_alive = False
    px4.run(1.5, until=lambda p: False)
    px4.estimator_alive = True  # too late: PX4 lands
    px4.run(90.0)
    assert px4.seq.phase is Phase.FAILSAFE and px4.seq.done and not px4.seq.success
    assert px4.seq.reason.startswith("estimate stale: last one 6")
    assert "PX4 accepted LAND and lands by itself (mode AUTO_LAND)" in px4.seq.reason
    assert [c[1] for c in px4.commands].count("land") == 1
    assert px4.nav == "AUTO_LAND"
    land_t = next(t for t, c, _ in px4.commands if c == "land")
    assert all(t < land_t for t, _ in px4.setpoints if t > t_kill)  # nothing after the LAND, even once it came back


def test_failsafe_watches_px4_land_until_it_disarms_commanding_nothing():
    px4 = make(mission=quick_mission(hold_s=30.0))
    _in_flight(px4)
    px4.estimator_alive = False
    px4.run(90.0)
    assert px4.seq.done and not px4.seq.success and px4.seq.phase is Phase.FAILSAFE
    assert px4.seq.reason.endswith("; PX4 accepted LAND and lands by itself (mode AUTO_LAND); landed and disarmed")
    assert px4.z == 0.0 and not px4.armed  # PX4 landed and disarmed by itself (auto-disarm)
    t_seen = _px4_landing_seen(px4)
    assert any(r.endswith("; watching until it disarms") for r in px4.reasons())
    assert all(t <= t_seen for t, _c, _m in px4.commands) and all(t <= t_seen for t, _ in px4.setpoints)


def test_failsafe_watch_is_bounded_when_px4_never_disarms():
    px4 = make(mission=quick_mission(hold_s=30.0), px4={"auto_disarm_s": None}, failsafe_watch_s=5.0)
    _in_flight(px4)
    px4.estimator_alive = False
    px4.run(90.0)
    assert px4.seq.done and not px4.seq.success
    assert px4.seq.reason.endswith("PX4 accepted LAND and lands by itself (mode AUTO_LAND); still armed after 5 s")
    assert px4.armed and px4.z == 0.0  # on the ground, PX4's business now
    t_done = px4.seq.timeline[-1][0]
    assert 5.0 < t_done - _px4_landing_seen(px4) <= 5.0 + 0.05


def test_unhealthy_estimate_in_flight_commands_land():
    px4 = make(mission=quick_mission(hold_s=30.0))
    _in_flight(px4)
    px4.estimate_healthy = False
    px4.run(1.0, until=lambda p: False)
    assert px4.seq.phase is Phase.FAILSAFE
    assert px4.seq.reason.startswith("estimator unhealthy: alt timeout while armed")
    assert [c[1] for c in px4.commands][-1] == "land"


def test_land_refused_in_failsafe_is_retried():
    px4 = make(mission=quick_mission(hold_s=30.0), replies={"land": [Reply(ok=False, result=4, texts=["busy"]),
                                                                      Reply(ok=True)]})
    _in_flight(px4)
    px4.estimator_alive = False
    px4.run(5.0, until=lambda p: False)
    assert [c[1] for c in px4.commands].count("land") == 2
    px4.run(20.0, until=lambda p: p.seq.done)  # PX4 lands it from the take-off climb
    assert px4.seq.done and "PX4 accepted LAND" in px4.seq.reason


def test_vehicle_leaving_offboard_stops_commanding_and_never_reenters():
    px4 = make(mission=quick_mission(hold_s=30.0))
    _in_flight(px4)
    n_cmd = len(px4.commands)
    px4.nav = "AUTO_LOITER"  # pilot switched to Hold (or PX4 failsafe)
    px4.failsafe = True
    px4.run(1.5, until=lambda p: p.seq.done)
    assert px4.seq.phase is Phase.ABORTED and not px4.seq.success
    assert px4.seq.reason == ("vehicle left OFFBOARD by itself: now AUTO_LOITER (PX4 failsafe); stopped commanding, "
                              "will not re-enter OFFBOARD or re-arm")
    t_abort = px4.t
    # PX4 lands, disarms; even when it comes back to OFFBOARD and disarmed the controller stays out
    px4.run(30.0, until=lambda p: False)
    px4.nav = px4.hb_nav = "OFFBOARD"
    px4.run(5.0, until=lambda p: False)
    assert len(px4.commands) == n_cmd
    assert all(t <= t_abort for t, _ in px4.setpoints)


def test_disarmed_in_flight_is_reported_and_not_rearmed():
    px4 = make(mission=quick_mission(hold_s=30.0))
    _in_flight(px4)
    px4.armed = px4.hb_armed = False
    px4.run(1.0, until=lambda p: p.seq.done)
    assert px4.seq.phase is Phase.ABORTED
    assert px4.seq.reason.startswith("PX4 disarmed the vehicle in flight (mode OFFBOARD)")
    px4.run(5.0, until=lambda p: False)
    assert [c[1] for c in px4.commands].count("arm") == 1


def test_disarmed_high_up_during_the_descent_is_no_landing():
    # PX4's land detector says "landed" whenever the vehicle is disarmed (MulticopterLandDetector::
    # _get_landed_state), so its landed state after a disarm says nothing about where the vehicle is
    px4 = make(mission=quick_mission(takeoff_m=20.0, hold_s=1.0), px4={"auto_disarm_s": None})
    px4.run(80.0, until=lambda p: p.seq.phase is Phase.LAND and -p.z < 15.0)
    px4.set_armed(False)  # the pilot's kill switch, or a PX4 failsafe
    px4.run(3.0, until=lambda p: p.seq.done)
    assert px4.seq.done and -px4.z > 5.0  # seen while the vehicle still falls
    assert px4.seq.phase is Phase.ABORTED and not px4.seq.success
    assert px4.seq.reason.startswith("PX4 disarmed the vehicle in flight")


def test_disarmed_on_the_ground_during_takeoff_says_so():
    px4 = make(mission=simple_mission(takeoff_m=2.0, hold_s=1.0), px4={"auto_disarm_s": None})
    px4.hover = 0.85  # cannot lift off
    # PX4 (or the pilot's kill switch) disarms it after a few seconds on the ground
    px4.hooks.append((lambda p: p.seq.phase is Phase.MISSION and p.t - p.phase_entries(Phase.MISSION)[0] > 3.0,
                      lambda p: p.set_armed(False)))
    px4.run(60.0)
    assert px4.z == 0.0
    assert px4.seq.phase is Phase.ABORTED
    assert px4.seq.reason.startswith("PX4 disarmed the vehicle on the ground (mode OFFBOARD)")


def test_link_lost_in_flight_is_a_failsafe():
    px4 = make(mission=quick_mission(hold_s=30.0), status_timeout_s=1.0)
    _in_flight(px4)
    px4.status_enabled = False
    px4.run(2.0, until=lambda p: p.seq.phase is Phase.FAILSAFE)
    assert px4.seq.reason.startswith("link lost while armed (no vehicle status from the bridge for 1.")


def test_stop_while_flying_lands():
    px4 = make(mission=quick_mission(hold_s=30.0))
    _in_flight(px4)
    actions = px4.seq.stop(px4.t, "SIGTERM")
    cmds = [a.request.command for a in actions if isinstance(a, SendCommand)]
    assert cmds == ["land"]
    assert px4.seq.phase is Phase.FAILSAFE
    assert "controller stopping (SIGTERM) while armed" in px4.seq.reason


def test_stop_before_arming_just_aborts():
    px4 = make()
    px4.run(20.0, until=lambda p: p.seq.phase is Phase.STREAM)
    actions = px4.seq.stop(px4.t, "SIGTERM")
    assert not [a for a in actions if isinstance(a, SendCommand)]
    assert px4.seq.phase is Phase.ABORTED and "was not armed" in px4.seq.reason


def test_step_timeout_lands_and_reports_mission_failure():
    px4 = make(mission=simple_mission(takeoff_m=2.0, hold_s=1.0))
    px4.auto_disarm_s = None
    px4.hover = 0.85  # a vehicle that cannot lift off at the 0.8 thrust clamp never reaches the altitude
    px4.run(120.0)
    assert px4.seq.done and not px4.seq.success
    assert px4.seq.phase is Phase.DONE
    assert "takeoff 2 m) not settled within 19 s" in px4.seq.reason


def test_status_published_on_change_and_at_10_hz():
    px4 = make()
    px4.run(5.0, until=lambda p: False)
    times = [t for t, _ in px4.statuses]
    assert len(times) >= 45
    gaps = [b - a for a, b in itertools.pairwise(times)]
    assert max(gaps) <= 0.1 + 0.021
    # every phase of those 5 s is published, in order (the script arms at 3 s); WAIT_ESTIMATE lasts
    # no time here (the estimate is there when the link comes up), so it is in the timeline only
    phases = [p for p, _ in itertools.groupby(st.phase for _, st in px4.statuses)]
    assert phases == ["WAIT_LINK", "STREAM", "REQUEST_OFFBOARD", "ARM", "MISSION"]
    assert px4.phase_path() == [Phase.WAIT_LINK, Phase.WAIT_ESTIMATE, Phase.STREAM, Phase.REQUEST_OFFBOARD,
                                Phase.ARM, Phase.MISSION]


def test_idle_setpoints_keep_50_hz_when_the_events_are_jittered():
    # events (estimates) every 1..9 ms at random: the idle stream stays on its 20 ms grid, so 20 s
    # of streaming give 1000 setpoints, not one per "first event at least 20 ms after the last"
    rng = random.Random(7)
    seq = Sequencer(quick_mission(), SequencerConfig(stream_s=60.0, heartbeat_lead_s=0.0))
    status = VehicleStatus(link_up=True, nav_state=4, nav_state_name="AUTO_LOITER", landed_state=1, prearm_ok=True)
    t, k, sent = 0.0, 0, []
    while t < 22.0:
        t += rng.uniform(0.001, 0.009)
        k += 1
        if k % 40 == 0:
            sent += [t for a in seq.on_status(status, t) if isinstance(a, SendSetpoint)]
        est = EstimatorState(t_us=round((30.0 + t) * 1e6), model="default", roll_rad=0.0, pitch_rad=0.0,
                             yaw_rate_rad_s=0.0, z_ned_m=0.0, vz_ned_m_s=0.0,
                             health=EstimatorHealth(initialised=True, healthy=True))
        sent += [t for a in seq.on_estimate(est, t) if isinstance(a, SendSetpoint)]
    assert seq.phase is Phase.STREAM
    window = [x for x in sent if 1.0 <= x < 21.0]
    assert 999 <= len(window) <= 1001
    # never more than one event late: the longest gap is the grid plus the longest event gap
    assert max(b - a for a, b in itertools.pairwise(sent)) < 0.02 + 0.009 + 1e-9


def test_estimates_not_newer_than_the_last_one_are_dropped_and_counted():
    px4 = make(mission=quick_mission(hold_s=30.0))
    _in_flight(px4)
    seq = px4.seq
    last = seq.est
    for t_us in (last.t_us - 4000, last.t_us):  # older, and a repeat of the same sample time
        actions = seq.on_estimate(_est(t_us, z=-10.0), px4.t)
        assert not [a for a in actions if isinstance(a, SendSetpoint)]  # no setpoint from an old sample
        assert seq.est is last
    assert seq.estimates_dropped == 2
    assert seq.on_estimate(_est(last.t_us + 4000), px4.t + 0.004)  # a newer one is used again
    assert seq.est.t_us == last.t_us + 4000 and seq.estimates_dropped == 2


def test_old_estimates_do_not_keep_the_estimate_fresh():
    # the estimator replays one old sample over and over: that is a stale estimate (failsafe)
    px4 = make(mission=quick_mission(hold_s=30.0))
    _in_flight(px4)
    old = px4.seq.est
    px4.estimator_alive = False
    px4.hooks.append((lambda p: p._take(p.seq.on_estimate(old, p.t)) and False, lambda p: None))
    px4.run(1.0, until=lambda p: p.seq.phase is Phase.FAILSAFE)
    assert px4.seq.phase is Phase.FAILSAFE
    assert px4.seq.reason.startswith("estimate stale")
    assert px4.seq.estimates_dropped > 10


def test_failsafe_never_overrides_the_pilot():
    refusal = Reply(ok=False, result=1, texts=["Command denied: busy"])
    px4 = make(mission=quick_mission(hold_s=30.0), replies={"land": [refusal] * 8})
    _in_flight(px4)
    px4.estimator_alive = False
    px4.run(3.0, until=lambda p: p.seq.retry == 1)
    assert px4.seq.phase is Phase.FAILSAFE and [c[1] for c in px4.commands].count("land") == 1
    px4.nav = px4.hb_nav = "POSCTL"  # the pilot takes over (shows in the next status)
    px4.run(3.0, until=lambda p: p.seq.done)
    assert px4.seq.done and not px4.seq.success
    assert px4.seq.reason.endswith("; PX4/pilot has control (mode POSCTL): stopped commanding")
    px4.run(10.0, until=lambda p: False)
    assert [c[1] for c in px4.commands].count("land") == 1  # no LAND after the pilot took over
    assert px4.nav == "POSCTL"


def test_failsafe_land_accepted_is_confirmed_in_the_status_and_retried_if_not():
    px4 = make(mission=quick_mission(hold_s=30.0), px4={"auto_disarm_s": None},
               replies={"land": [Reply(ok=True, apply=False), Reply(ok=True)]})
    _in_flight(px4)
    px4.estimator_alive = False
    px4.run(1.5, until=lambda p: False)
    assert [c[1] for c in px4.commands].count("land") == 1
    assert px4.seq.phase is Phase.FAILSAFE and not px4.seq.done  # the ack alone does not finish it
    px4.run(90.0)
    assert px4.seq.done
    assert "PX4 accepted LAND but the status still shows OFFBOARD after 2.5 s; retry 1/8 in 0.5 s" in px4.reasons()
    assert [c[1] for c in px4.commands].count("land") == 2
    assert "; PX4 accepted LAND and lands by itself (mode AUTO_LAND)" in px4.seq.reason
    t_seen = _px4_landing_seen(px4)
    t_hb = min(h for h in px4.heartbeats if h >= max(t for t, c, _ in px4.commands if c == "land"))
    assert t_seen >= t_hb  # only once a heartbeat (the status) showed AUTO_LAND


def test_stop_with_an_arm_command_in_flight_waits_for_it_and_disarms_if_accepted():
    px4 = make(replies={"arm": [Reply(ok=True, delay_s=1.0)]}, px4={"auto_disarm_s": None})
    _stop_when(px4, lambda p: any(c[1] == "arm" for c in p.commands))
    px4.run(20.0)
    assert px4.seq.done and not px4.seq.success
    assert px4.seq.phase is Phase.ABORTED
    assert px4.seq.reason == ("controller stopped (SIGTERM) during ARM; PX4 accepted the arm command that was in "
                              "flight: disarmed it again")
    assert any(r.startswith("controller stopped (SIGTERM) during ARM: waiting up to 4 s for the answer to the arm "
                            "command in flight") for r in px4.reasons())
    assert [c[1] for c in px4.commands] == ["set_mode", "arm", "disarm"]
    px4.run(3.0, until=lambda p: False)
    assert not px4.armed  # nobody left an armed vehicle behind


def test_stop_with_an_arm_command_in_flight_that_is_refused_just_aborts():
    px4 = make(replies={"arm": [Reply(ok=False, result=1, texts=["Arming denied: busy"], delay_s=1.0)]})
    _stop_when(px4, lambda p: any(c[1] == "arm" for c in p.commands))
    px4.run(20.0)
    assert px4.seq.phase is Phase.ABORTED
    assert px4.seq.reason == "controller stopped (SIGTERM) during ARM; PX4 refused the arm command in flight"
    assert [c[1] for c in px4.commands] == ["set_mode", "arm"]  # no retry, no disarm
    assert not px4.armed


def test_abort_with_an_arm_command_in_flight_disarms_if_px4_armed():
    # PX4 leaves OFFBOARD while the arm request is in flight (max_retries 0: that aborts), then
    # accepts the arm: the vehicle would sit armed in Hold with nobody in control
    px4 = make(replies={"arm": [Reply(ok=True, delay_s=1.0)]}, px4={"auto_disarm_s": None}, max_retries=0)

    def leave(p: ScriptedPX4) -> None:
        p.nav = p.hb_nav = "AUTO_LOITER"

    px4.hooks.append((lambda p: any(c[1] == "arm" for c in p.commands), leave))
    px4.run(20.0)
    assert px4.seq.phase is Phase.ABORTED
    assert px4.seq.reason == ("PX4 keeps leaving OFFBOARD before arming (now AUTO_LOITER); PX4 accepted the arm "
                              "command that was in flight: disarmed it again")
    assert [c[1] for c in px4.commands] == ["set_mode", "arm", "disarm"]
    px4.run(3.0, until=lambda p: False)
    assert not px4.armed


def test_stop_after_arming_before_the_mission_disarms_instead_of_landing():
    px4 = make(px4={"auto_disarm_s": None})
    _stop_when(px4, lambda p: p.seq.armed_by_us and p.seq.phase is Phase.ARM)
    px4.run(20.0)
    assert px4.seq.phase is Phase.ABORTED
    assert px4.seq.reason == "controller stopped (SIGTERM) during ARM; PX4 accepted the arm command: disarmed it again"
    assert [c[1] for c in px4.commands] == ["set_mode", "arm", "disarm"]
    assert not px4.armed


def test_stop_in_failsafe_between_land_retries_still_retries_land():
    busy = Reply(ok=False, result=1, texts=["Command denied: busy"])
    px4 = make(mission=quick_mission(hold_s=30.0), replies={"land": [busy, busy, Reply(ok=True)]})
    _in_flight(px4)
    px4.estimator_alive = False
    _stop_when(px4, lambda p: p.seq.retry == 1)  # SIGTERM while waiting for the first retry
    px4.run(90.0)
    assert [c[1] for c in px4.commands].count("land") == 3
    assert "PX4 accepted LAND and lands by itself (mode AUTO_LAND)" in px4.seq.reason


def test_stop_after_touchdown_finishes_disarming():
    px4 = make(px4={"land_detect_s": 1.5, "auto_disarm_s": None})
    _stop_when(px4, lambda p: p.seq.phase is Phase.DISARM)
    px4.run(80.0)
    assert px4.seq.phase is Phase.DONE and px4.seq.success
    assert [c[1] for c in px4.commands] == ["set_mode", "arm", "disarm"]  # no LAND on the ground
    assert not px4.armed


def test_expire_finishes_with_what_was_left_undone():
    px4 = make(mission=quick_mission(hold_s=30.0), replies={"land": [Reply(ok=True, delay_s=1e9)]})
    _in_flight(px4)
    px4._take(px4.seq.stop(px4.t, "SIGTERM"))
    px4.run(1.0, until=lambda p: False)
    assert not px4.seq.done
    px4.seq.expire(px4.t, "the controller exits 8 s after the stop request")
    assert px4.seq.done and not px4.seq.success
    assert px4.seq.reason.endswith("; unfinished: the controller exits 8 s after the stop request")


def test_the_stream_waits_until_the_bridge_shows_our_setpoints_forwarded():
    px4 = make()
    px4.gate = "forwarded"
    px4.run(80.0)
    assert px4.seq.success, px4.reasons()
    assert not any("streaming, but" in r for r in px4.reasons())
    assert px4.seq.result().first_setpoint_to_armed_s < 1.5


@pytest.mark.parametrize(("fate", "holder", "said"), [
    ("refused", None, r"the bridge refuses our setpoints \(.* refused; last: stale: they arrive 180 ms old"),
    ("unheard", None, "the bridge has heard none of our setpoints .*may this identity publish"),
    ("unheard", "intruder@1", "the vehicle is held by another setpoint source: intruder@1"),
])
def test_a_stream_the_bridge_refuses_never_asks_for_offboard_and_says_why(fate, holder, said):
    import re
    px4 = make(start_timeout_s=5.0)
    px4.gate, px4.sp_holder = fate, holder
    if holder is not None:
        px4.sp_counts = [0, 0]
        px4.gate = "refused"
        px4.sp_reason = "other_source"
    px4.run(30.0)
    assert px4.seq.done and not px4.seq.success
    assert "set_mode" not in [c[1] for c in px4.commands] and "arm" not in [c[1] for c in px4.commands]
    assert any(re.search(said, r) for r in px4.reasons()), px4.reasons()[-3:]


@pytest.mark.parametrize(("fate", "reason", "said"), [
    ("refused", "stale", "the bridge refused .* of our setpoints in 1.0 s, forwarded \\d+ \\(last: stale: they arrive "
                         "180 ms old"),
    ("refused", "other_source", "last: other_source: the vehicle is held by"),
    ("unheard", "", "the bridge heard \\d+ of our .* setpoints in 1.0 s"),
])
def test_setpoints_refused_in_flight_end_in_failsafe_land(fate, reason, said):
    import re
    px4 = make(mission=quick_mission(hold_s=30.0))
    px4.gate = "forwarded"
    _in_flight(px4)
    t0 = px4.t
    px4.gate, px4.sp_reason = fate, reason
    px4.run(3.0, until=lambda p: p.seq.phase is Phase.FAILSAFE)
    assert px4.seq.phase is Phase.FAILSAFE
    assert 0.4 <= px4.t - t0 <= 1.5  # most of one watch window refused
    assert re.search(said, px4.seq.reason), px4.seq.reason
    assert [c[1] for c in px4.commands][-1] == "land"


def test_a_few_refusals_in_flight_are_tolerated():
    px4 = make(mission=quick_mission(hold_s=8.0))
    px4.gate = "forwarded"
    _in_flight(px4)
    px4.sp_counts[1] += 3  # three stale ones (a scheduling hiccup)
    px4.run(80.0)
    assert px4.seq.success, px4.reasons()


def test_a_hole_is_ridden_through_level_at_hover_thrust_and_the_mission_resumes():
    px4 = make(mission=quick_mission(hold_s=6.0))
    px4.run(60.0, until=lambda p: p.seq.runner.index == 1 and p.t - p.seq.runner.step_t > 2.0)
    t_hole, z0 = px4.t, px4.z
    px4.estimator_alive = False
    px4.run(0.5, until=lambda p: False)
    px4.estimator_alive = True
    hole = [(t, sp) for t, sp in px4.setpoints if t_hole + 0.07 <= t <= t_hole + 0.5]
    assert len(hole) >= 20  # fresh setpoints at 50 Hz throughout
    assert all(abs(sp.q_wxyz[1]) < 1e-9 and abs(sp.q_wxyz[2]) < 1e-9 for _, sp in hole)
    assert abs(px4.z - z0) < 0.05  # the hover thrust held it
    px4.run(80.0)
    assert px4.seq.success and px4.seq.ride_throughs == 1, px4.reasons()
    assert 0.45 <= px4.seq.longest_hole_s <= 0.55
    assert any("estimates back after a" in r for r in px4.reasons())


def test_the_controllers_own_stall_is_not_taken_for_an_estimate_hole():
    px4 = make(mission=quick_mission(hold_s=6.0))
    _in_flight(px4)
    seq = px4.seq
    # the process was stopped 0.8 s: nothing came in, nothing went out; then it runs again
    px4.t += 0.8
    px4._take(seq.resumed_after_stall(px4.t, 0.8))
    px4._take(seq.tick(px4.t))
    assert seq.phase is Phase.MISSION and seq.own_stalls == 1 and seq.ride_throughs == 0
    px4.run(80.0)
    assert seq.success, px4.reasons()
    # without the shell's word the same silence is an estimate gone stale
    px4 = make(mission=quick_mission(hold_s=6.0))
    _in_flight(px4)
    px4.t += 0.8
    px4._take(px4.seq.tick(px4.t))
    assert px4.seq.phase is Phase.FAILSAFE and "estimate stale" in px4.seq.reason


def test_ride_through_must_start_before_the_estimate_goes_stale():
    with pytest.raises(ValueError, match="ride_through_after_s"):
        SequencerConfig(ride_through_after_s=0.7, estimate_timeout_s=0.6).validate()
