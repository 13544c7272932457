"""The scripted PX4 the sequencer's tests share (pure: events in, actions out, no clock).

``ScriptedPX4`` plays the bridge + PX4: it publishes VehicleStatus at 5 Hz with the mode and
armed bit changing only on PX4's 1 Hz heartbeat, answers command requests after a delay with
scripted results and status texts, and moves a point mass with the thrust the sequencer sends
while armed in OFFBOARD. The estimator is a scripted stream of EstimatorState at 250 Hz.

Its land detector is PX4's on the point that matters for landing (MulticopterLandDetector.cpp):
the vehicle is "landed" only on the ground, without vertical motion AND with the thrust PX4
applies at most ``LAND_THRUST_MAX`` (MPC_MANTHR_MIN + 0.01), for ``land_detect_s``; disarmed it is
landed (wherever it is) after the landed hysteresis. A disarm is refused ("Disarming denied: not
landed") unless landed, and PX4 disarms by itself ``auto_disarm_s`` after it concluded landed,
once it has taken off (COM_DISARM_LAND). PX4's position controller (``setpoint_kind =
"position"``) is a PD on the height toward the last position setpoint's z, through the same thrust.

The helpers below build a sequencer with it (:func:`make`), fly it to a point (:func:`in_flight`),
stop it on a condition (:func:`stop_when`) and read its timeline.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from harness.vehicle_model import VehicleModel
from schemas.messages import (
    EstimatorHealth,
    EstimatorState,
    LinkStats,
    LocalPosition,
    SetpointSourceStats,
    VehicleCommandResult,
    VehicleStatus,
)
from services.controller.actions import PublishStatus, SendCommand, SendPositionSetpoint, SendSetpoint
from services.controller.altitude import AltitudeGains
from services.controller.mission import Mission, simple_mission
from services.controller.sequencer import Phase, Sequencer
from services.controller.sequencer_config import SequencerConfig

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
        self.position_setpoints: list[tuple[float, SendPositionSetpoint]] = []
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
            elif isinstance(a, SendPositionSetpoint):
                self.position_setpoints.append((self.t, a))
                self.setpoint(self.position_thrust(a.z_ned_m), self.t)
            elif isinstance(a, SendCommand):
                self.commands.append((self.t, a.request.command, a.request.mode))
                queue = self.replies.get(a.request.command, [])
                reply = queue.pop(0) if queue else Reply(ok=True)
                self.pending.append((self.t + reply.delay_s, a, reply))
            elif isinstance(a, PublishStatus):
                self.statuses.append((self.t, a.status))
        if self.seq.phase is not self.phases[-1]:
            self.phases.append(self.seq.phase)

    def position_thrust(self, z_sp_ned_m: float) -> float:
        """PX4's position controller, vertically: a PD on the height toward ``z_sp_ned_m``."""
        return min(0.9, max(0.0, self.hover * (1 + 0.4 * (self.z - z_sp_ned_m) + 0.6 * self.vz)))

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


def ground_contact_and_landed_times(px4: ScriptedPX4) -> dict:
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


def in_flight(px4: ScriptedPX4) -> None:
    px4.run(60.0, until=lambda p: p.seq.phase is Phase.MISSION and -p.z > 1.5)
    assert px4.seq.phase is Phase.MISSION


def px4_landing_seen(px4: ScriptedPX4, how: str = "PX4 accepted LAND and lands by itself (mode AUTO_LAND)"):
    """When the FAILSAFE saw PX4 landing by itself (after which it commands nothing more; it may
    watch PX4 land until it disarms before it is done), or None."""
    return next((t for t, p, r in px4.seq.timeline if p == "FAILSAFE" and how in r), None)


def estimate_at(t_us: int, z: float = -1.0) -> EstimatorState:
    return EstimatorState(t_us=t_us, model="default", roll_rad=0.0, pitch_rad=0.0, yaw_rate_rad_s=0.0, z_ned_m=z,
                          vz_ned_m_s=0.0, health=EstimatorHealth(initialised=True, healthy=True))


def stop_when(px4: ScriptedPX4, cond: Callable[[ScriptedPX4], bool], reason: str = "SIGTERM") -> None:
    px4.hooks.append((cond, lambda p: p._take(p.seq.stop(p.t, reason))))
