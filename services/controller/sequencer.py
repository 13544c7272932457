"""The offboard sequencer: an explicit state machine, pure (no I/O, no clock of its own).

It consumes events (vehicle status, status texts, estimates, local position, command results,
time ticks; ``now`` is always an argument, monotonic seconds) and returns actions (send this
setpoint, send this command request, publish this status). The shell (``app.py``) or a batch
simulation (``bench/report_controller.py``) carries the actions out, so the same code flies in
both and is testable against a scripted status stream.

Phases::

    WAIT_LINK -> WAIT_ESTIMATE -> STREAM -> REQUEST_OFFBOARD -> ARM -> MISSION -> LAND -> DISARM -> DONE
                                                                          \\        \\
                                                                       FAILSAFE   ABORTED   (terminal)

- WAIT_LINK: a fresh VehicleStatus with ``link_up`` (and the vehicle disarmed).
- WAIT_ESTIMATE: a fresh (by local receive time) and healthy estimate.
- STREAM: idle setpoints (level, idle thrust) for at least ``stream_s``: PX4 only accepts
  OFFBOARD / arming while the offboard signal is present.
- REQUEST_OFFBOARD: ``set_mode OFFBOARD`` through the bridge's query, then confirmed in the status.
- ARM: ``arm``, then confirmed in the status.
- MISSION: the mission steps (take off, hold, altitude steps) with the altitude cascade.
- LAND: controlled descent; touchdown from PX4's landed state and the vertical speed.
- DISARM: ``disarm`` (or PX4 disarming by itself after landing), confirmed in the status.
- FAILSAFE: estimate stale or unhealthy, or the link lost, while armed (or the controller is
  stopping in flight): stop offboard control and command PX4 to LAND (PX4 lands by itself), but
  only while the status still shows OFFBOARD. Terminal once the status shows PX4 landing
  (AUTO_LAND, DESCEND, PRECLAND), any other mode (PX4 or the pilot has control), the vehicle
  disarmed, or LAND given up.
- ABORTED: the vehicle left OFFBOARD or disarmed by itself (pilot or PX4 failsafe): stop
  commanding, never re-arm or re-enter OFFBOARD. Also: retries exhausted, start timeout, stop
  before the mission. An arm command still in flight when stopping or aborting is waited for
  (``arm_answer_wait_s``); if PX4 accepted it, the vehicle is disarmed again first.

Every failed command or confirmation is retried with exponential backoff up to
``max_retries``; the reason says what PX4 said ("PX4 refused arming: Preflight Fail: heading
estimate not stable; retry 2/5 in 1 s").
"""

from __future__ import annotations

import math
from collections import deque
from enum import StrEnum

from schemas.enums import LandedState
from schemas.frames import euler_to_quat
from schemas.messages import (
    ControllerStatus,
    EstimatorState,
    LocalPosition,
    VehicleCommandRequest,
    VehicleCommandResult,
    VehicleStatus,
)
from services.controller.actions import (
    Action,
    PublishStatus,
    SendCommand,
    SendPositionSetpoint,
    SendSetpoint,
)
from services.controller.altitude import (
    AltitudeController,
    AltitudeGains,
    HorizontalGains,
    HorizontalHold,
)
from services.controller.command_channel import CommandChannel
from services.controller.mission import Mission, MissionResult
from services.controller.mission_runner import MissionRunner
from services.controller.sequencer_config import SequencerConfig
from services.controller.setpoint_watch import SetpointWatch
from services.controller.touchdown import TouchdownDetector
from services.controller.vehicle_view import describe_refusal, is_landing, is_offboard, mode_name


class Phase(StrEnum):
    WAIT_LINK = "WAIT_LINK"
    WAIT_ESTIMATE = "WAIT_ESTIMATE"
    STREAM = "STREAM"
    REQUEST_OFFBOARD = "REQUEST_OFFBOARD"
    ARM = "ARM"
    MISSION = "MISSION"
    LAND = "LAND"
    DISARM = "DISARM"
    DONE = "DONE"
    FAILSAFE = "FAILSAFE"
    ABORTED = "ABORTED"


PRE_ARM = (Phase.WAIT_LINK, Phase.WAIT_ESTIMATE, Phase.STREAM, Phase.REQUEST_OFFBOARD, Phase.ARM)
FLIGHT = (Phase.MISSION, Phase.LAND)


class Sequencer:
    """The state machine plus the control law. Call the ``on_*`` methods, :meth:`tick` and :meth:`stop`."""

    def __init__(
        self,
        mission: Mission,
        config: SequencerConfig | None = None,
        gains: AltitudeGains | None = None,
        horizontal: HorizontalGains | None = None,
        source: str = "",
    ) -> None:
        self.cfg = config or SequencerConfig()
        self.source = source  # the name our setpoints carry (AttitudeSetpoint.source)
        self.cfg.validate()
        self.mission = mission
        self.alt = AltitudeController(gains)
        self.hold = HorizontalHold(horizontal or HorizontalGains())
        self.phase = Phase.WAIT_LINK
        self.reason = "waiting for the bridge's vehicle status"
        self.done = False
        self.success = False
        self.t_start: float | None = None
        self.phase_t = 0.0
        self.timeline: list[tuple[float, str, str]] = []
        # inputs
        self.status: VehicleStatus | None = None
        self.status_t = -math.inf
        self.est: EstimatorState | None = None
        self.est_t = -math.inf
        self.est_problem = "no estimate yet from the estimator"
        self._alt_resets: int | None = None  # the estimator's count of altimeter resets, last seen
        self._alt_reset_t = -math.inf  # when it last changed (our clock)
        self._est_prev_t_us: int | None = None
        self._est_prev_recv = -math.inf
        self.lp: LocalPosition | None = None
        self.lp_t = -math.inf
        self._lp_prev_t_us: int | None = None
        self.px4_yaw: float | None = None
        self.texts: deque[tuple[float, str]] = deque(maxlen=32)
        self._hb_t: float | None = None  # when PX4's last heartbeat reached the bridge (our clock)
        self._prearm_wait_t: float | None = None  # since when PX4 has reported pre-arm checks failing
        self._wait_kind = ""
        # commands (one in flight, retries with backoff, arm commands tracked until answered)
        c = self.cfg
        self.commands = CommandChannel(c.command_timeout_s, c.answer_grace_s, c.backoff_s, c.backoff_max_s,
                                       c.max_retries)
        self._offboard_losses = 0
        # sequence
        self.yaw_sp = 0.0 if self.cfg.yaw_rad is None else self.cfg.yaw_rad
        self._stream_t: float | None = None
        self._stream_count = 0
        self._idle_next = -math.inf  # the next slot on the idle setpoints' fixed grid
        self._sp_due_us: float | None = None  # IMU time of the next flight setpoint's slot (max_setpoint_hz)
        self.estimates_not_answered = 0  # estimates faster than max_setpoint_hz (the law ran, no setpoint)
        self.first_setpoint_t: float | None = None
        self.armed_t: float | None = None  # arm accepted
        self.armed_by_us = False
        self._seen_armed = False
        self.takeoff_t: float | None = None
        self.touchdown_t: float | None = None
        self.z_ground: float | None = None
        self.runner = MissionRunner(mission, self.cfg.settle_s)  # the steps: which, since when, settled
        c = self.cfg
        self.touchdown = TouchdownDetector(c.slow_height_m, c.still_vz_m_s, c.still_s, c.contact_thrust_margin,
                                           c.touchdown_vz_m_s)
        self._cut = (0.0, 0.0)  # thrust cut after ground contact: (started at, from thrust)
        self.touchdown_vz: float | None = None  # peak estimated descent speed in the last second before touchdown
        self._stream_stopped = False
        self._failsafe_reason = ""
        self._land_accepted = False
        self._landed_armed_since: float | None = None  # statuses while armed say "on the ground" since
        self._px4_landing_since: float | None = None  # FAILSAFE: PX4 seen landing by itself since
        self._px4_landing_how = ""
        # stopping / aborting before the mission with an arm command in flight (or accepted): the
        # reason, and what became of that arm command
        self._closing = ""
        self._closing_note = ""
        self.estimates_dropped = 0  # estimates not newer (t_us) than the previous one
        # estimate holes ridden through (level at hover thrust), and the longest one (s)
        self.ride_throughs = 0
        self.longest_hole_s = 0.0
        self._hole_since: float | None = None  # riding through a hole that began then (last estimate)
        self.own_stalls = 0  # times this process did not run for a while (SIGSTOP, starvation)
        self.longest_own_stall_s = 0.0
        # (our time, our setpoints sent, the bridge's count of ours forwarded, refused) per status
        self.setpoint_watch = SetpointWatch(source, self.cfg.setpoint_watch_s)
        self.positions_dropped = 0  # the same for PX4's local position
        # outputs
        self.z_sp: float = math.nan
        self.vz_sp: float = math.nan
        self.thrust: float = math.nan
        self.roll_sp = 0.0
        self.pitch_sp = 0.0
        self.setpoints_sent = 0
        self._last_pub_t = -math.inf
        self._last_pub_key: tuple | None = None

    # --- public API -------------------------------------------------------------------------

    def on_status(self, status: VehicleStatus, now: float) -> list[Action]:
        self._begin(now)
        self.status = status
        self.status_t = now
        age = status.link.last_heartbeat_age_s
        if math.isfinite(age) and 0.0 <= age < 5.0:
            self._hb_t = now - age
        if status.armed and self.armed_by_us:
            self._seen_armed = True
        self.setpoint_watch.on_status(now, status, self.setpoints_sent)
        if status.armed:
            if status.landed_state != LandedState.ON_GROUND:
                self._landed_armed_since = None
            elif self._landed_armed_since is None:
                self._landed_armed_since = now
        return self._advance(now, [])

    def on_text(self, text: str, now: float) -> list[Action]:
        self._begin(now)
        self.texts.append((now, text))
        return self._advance(now, [])

    def on_px4_yaw(self, yaw_rad: float, now: float) -> list[Action]:
        if math.isfinite(yaw_rad):
            self.px4_yaw = yaw_rad
        return []

    def on_local_position(self, lp: LocalPosition, now: float) -> list[Action]:
        self._begin(now)
        vals = (lp.x_ned_m, lp.y_ned_m, lp.vx_ned_m_s, lp.vy_ned_m_s)
        if self.px4_flies:
            vals += (lp.z_ned_m, lp.vz_ned_m_s)
        if not (lp.xy_valid and lp.v_xy_valid and all(math.isfinite(v) for v in vals)):
            self.lp = None
            return []
        if self._lp_prev_t_us is not None and lp.t_us <= self._lp_prev_t_us:
            self.positions_dropped += 1  # not newer than the last one: never hold on an old sample
            return []
        dt = self._dt(lp.t_us, self._lp_prev_t_us, now - self.lp_t)
        self._lp_prev_t_us = lp.t_us
        self.lp, self.lp_t = lp, now
        if self.px4_flies:
            actions: list[Action] = []
            if self.phase is Phase.MISSION and not self._estimate_problem(now) and not self._link_problem(now):
                self._fly_position(now, actions)
            return self._advance(now, actions)
        if self.mission.position_hold and self.phase in FLIGHT and not self._landed():
            self.roll_sp, self.pitch_sp = self.hold.update(
                lp.x_ned_m, lp.y_ned_m, lp.vx_ned_m_s, lp.vy_ned_m_s, self.yaw_sp, dt)
        else:
            self.roll_sp = self.pitch_sp = 0.0
        return []

    def on_estimate(self, est: EstimatorState, now: float) -> list[Action]:
        self._begin(now)
        prev = self._est_prev_t_us
        if prev is not None and est.t_us <= prev:
            # not newer than the last one (reordered or repeated): never compute a setpoint from an
            # old sample, and it does not make the estimate fresh. Before streaming, a jump back of
            # more than a second is PX4's boot clock restarting (a reboot): start over from it.
            if not (self.phase in (Phase.WAIT_LINK, Phase.WAIT_ESTIMATE) and prev - est.t_us > 1_000_000):
                self.estimates_dropped += 1
                return []
            self._est_prev_t_us = None
        vals = (est.roll_rad, est.pitch_rad, est.z_ned_m, est.vz_ned_m_s)
        if not all(math.isfinite(v) for v in vals):
            self.est_problem = "estimate has non-finite values"
            return self._advance(now, [])
        if not est.health.initialised:
            self.est_problem = "estimator not initialised" + (f": {est.health.reason}" if est.health.reason else "")
        elif not est.health.healthy:
            self.est_problem = "estimator unhealthy" + (f": {est.health.reason}" if est.health.reason else "")
        else:
            self.est_problem = ""
        dt = self._dt(est.t_us, self._est_prev_t_us, now - self._est_prev_recv)
        self._est_prev_t_us, self._est_prev_recv = est.t_us, now
        if self._hole_since is not None:
            hole = now - self._hole_since
            self.longest_hole_s = max(self.longest_hole_s, hole)
            self._hole_since = None
            if self.phase in FLIGHT:
                self._set_reason(now, f"estimates back after a {hole * 1000:.0f} ms hole: flying on")
        if self._alt_resets is not None and est.health.alt_resets != self._alt_resets:
            self._alt_reset_t = now
        self._alt_resets = est.health.alt_resets
        self.est, self.est_t = est, now
        actions: list[Action] = []
        self._advance(now, actions)
        if not self.est_problem and self.phase in FLIGHT and not self.px4_flies:
            self._fly(est, dt, now, actions)
            self._advance(now, actions)
        return actions

    def on_command_result(self, token: int, result: VehicleCommandResult | None, error: str,
                          now: float) -> list[Action]:
        self._begin(now)
        ok = result is not None and result.ok
        actions: list[Action] = []
        answered = self.commands.answered(token)
        if self.commands.is_arm(token):
            if ok:
                # the vehicle is armed whatever we wait for now: from here on, loss of the estimate
                # or of the link is a failsafe
                self.armed_t = self.armed_t if self.armed_t is not None else now
                self.armed_by_us = True
                if self._closing and not self._closing_note:
                    self._closing_note = "PX4 accepted the arm command that was in flight"
                if self.done and self.phase is Phase.ABORTED and not self._seen_armed:
                    # an answer later than we waited for: the vehicle is armed on the ground with
                    # nobody in control; disarm it (once; we are done)
                    self._set_reason(now, f"{self.reason}; PX4 accepted a late arm command: disarming")
                    self._send(now, actions, "disarm")
                    self.commands.drop()
            elif self._closing and not self._closing_note:
                self._closing_note = ("the arm command in flight got no answer" if result is None or result.result < 0
                                      else "PX4 refused the arm command in flight")
        if answered is None:
            return self._advance(now, actions)  # an answer to a command we no longer wait for
        command, sent_t = answered.command, answered.sent_t
        phase_command = {Phase.REQUEST_OFFBOARD: "set_mode", Phase.ARM: "arm", Phase.DISARM: "disarm",
                         Phase.FAILSAFE: "land", Phase.LAND: "land" if self.px4_flies else None}.get(self.phase)
        if command == phase_command and not self.done and not (self._closing and command != "disarm"):
            if ok:
                self.commands.accepted(now)
                self._land_accepted = self._land_accepted or command == "land"
            else:
                texts = [t for (tt, t) in self.texts if tt >= sent_t - 0.2]
                if command == "arm":
                    # PX4 names the failing check once, when it starts failing ("Preflight Fail: ..."),
                    # and at the refusal only says "Resolve system health failures first"
                    texts = [t for (tt, t) in self.texts
                             if sent_t - 30.0 <= tt < sent_t - 0.2 and "preflight fail" in t.lower()][-1:] + texts
                self._attempt_failed(now, describe_refusal(command, result, error, texts))
        return self._advance(now, actions)

    def tick(self, now: float) -> list[Action]:
        self._begin(now)
        return self._advance(now, [])

    def resumed_after_stall(self, now: float, stalled_s: float) -> list[Action]:
        """The shell saw that this process did not run for ``stalled_s`` (SIGSTOP, a starved CPU):
        its inputs did not age while it was stopped, they simply could not be received. Their ages
        are counted from before the stall again, so the stall of the controller is not taken for a
        hole in the estimate; what the others really missed still shows. Nothing stale is sent:
        setpoints are computed afresh from what arrives now (PX4's failsafe acts on a stall longer
        than COM_OF_LOSS_T)."""
        self._begin(now)
        if stalled_s <= 0 or not math.isfinite(stalled_s):
            return []
        self.own_stalls += 1
        self.longest_own_stall_s = max(self.longest_own_stall_s, stalled_s)
        self.est_t += stalled_s
        self.lp_t += stalled_s
        self.status_t += stalled_s
        if self._hole_since is not None:
            self._hole_since += stalled_s
        self.setpoint_watch.forget()  # setpoints queued before the stall may arrive late: judge afresh
        # an event, not the phase's reason: the shell logs it, and a FAILSAFE keeps saying why
        return self._advance(now, [])

    def stop(self, now: float, reason: str = "stop requested") -> list[Action]:
        """The shell is shutting down. In flight: FAILSAFE (command PX4 to LAND); after touchdown:
        finish disarming; before the mission: abort, but first wait for an arm command in flight and
        disarm again if PX4 armed. The shell keeps feeding events and ticks until :attr:`done` (or
        its own deadline, then :meth:`expire`). Returns the actions."""
        self._begin(now)
        actions: list[Action] = []
        if self.done:
            return actions
        p = self.phase
        if self._closing:
            pass  # already making sure the vehicle is left disarmed
        elif p in FLIGHT:
            self._enter_failsafe(now, f"controller stopping ({reason}) while armed")
            self._run_failsafe(now, actions)
        elif p is Phase.DISARM:
            self._set_reason(now, f"controller stopping ({reason}) after touchdown: disarming first")
        elif p in PRE_ARM:
            why = f"controller stopped ({reason}) during {p.value}"
            if self.armed_by_us or self._arm_in_flight(now):
                self._begin_closing(now, why)
                self._step(now, actions)
            else:
                self._abort(now, f"{why}; the vehicle was not armed")
        # FAILSAFE: carries on (LAND retries, confirmation in the status)
        self._publish(now, actions, force=True)
        return actions

    def expire(self, now: float, why: str) -> None:
        """The shell gives up waiting (its stop deadline): finish, saying what was left undone."""
        if not self.done:
            self.commands.drop()
            self._finish(now, False, f"{self.reason}; unfinished: {why}")

    def result(self) -> MissionResult:
        t0 = self.t_start or 0.0
        arm = None
        if self.first_setpoint_t is not None and self.armed_t is not None:
            arm = self.armed_t - self.first_setpoint_t
        flight = None
        if self.takeoff_t is not None and self.touchdown_t is not None:
            flight = self.touchdown_t - self.takeoff_t
        done_steps = self.runner.completed + (1 if self.phase is Phase.DONE else 0)
        return MissionResult(
            success=self.success, phase=self.phase.value, reason=self.reason, steps_completed=done_steps,
            steps_total=len(self.mission.steps), timeline=[(t - t0, p, r) for (t, p, r) in self.timeline],
            first_setpoint_to_armed_s=arm, flight_time_s=flight, touchdown_vz_m_s=self.touchdown_vz,
        )

    def status_message(self, now_t_us: int = 0) -> ControllerStatus:
        step = self.runner.step
        s = self.status
        alt_sp = math.nan
        if math.isfinite(self.z_sp) and self.z_ground is not None:
            alt_sp = self.z_ground - self.z_sp
        return ControllerStatus(
            t_us=now_t_us, phase=self.phase.value, reason=self.reason, retry=self.retry,
            max_retries=self.cfg.max_retries, mission_step=self.runner.index,
            mission_step_name=step.name if step else "", z_setpoint_ned_m=self.z_sp,
            vz_setpoint_ned_m_s=self.vz_sp, thrust=self.thrust, hover_thrust=self.alt.hover,
            altitude_setpoint_m=alt_sp, setpoint_kind=self.cfg.setpoint_kind,
            nav_state_name=mode_name(s), armed=bool(s and s.armed), done=self.done, success=self.success,
        )

    # --- helpers ----------------------------------------------------------------------------

    def _begin(self, now: float) -> None:
        if self.t_start is None:
            self.t_start = now
            self.phase_t = now
            self.timeline.append((now, self.phase.value, self.reason))

    @staticmethod
    def _dt(t_us: int, prev_t_us: int | None, recv_dt: float) -> float:
        if prev_t_us is not None and t_us > prev_t_us:
            dt = (t_us - prev_t_us) * 1e-6
            if dt < 0.1:
                return dt
        if math.isfinite(recv_dt) and 0 < recv_dt < 0.1:
            return recv_dt
        return 0.0

    def _set_phase(self, now: float, phase: Phase, reason: str) -> None:
        if phase is not self.phase:
            self.phase = phase
            self.phase_t = now
            self.commands.new_round()
        self._set_reason(now, reason)

    def _set_reason(self, now: float, reason: str) -> None:
        if reason != self.reason or not self.timeline or self.timeline[-1][1] != self.phase.value:
            self.reason = reason
            self.timeline.append((now, self.phase.value, reason))

    def _finish(self, now: float, success: bool, reason: str) -> None:
        self.done = True
        self.success = success
        self._set_reason(now, reason)

    def _abort(self, now: float, reason: str) -> None:
        if not self._closing and self.phase in PRE_ARM and self._arm_in_flight(now):
            # PX4 may still arm: find out (bounded) before letting go, and disarm if it did
            self._begin_closing(now, reason)
            return
        if self._closing:
            parts = [self._closing]
            note = self._closing_note or ("the vehicle was not armed" if not self.armed_by_us else "")
            if note:
                parts.append(note)
            if reason != self._closing:
                parts.append(reason)
            reason = "; ".join(parts)
        self.commands.drop()
        self._set_phase(now, Phase.ABORTED, reason)
        self._finish(now, False, reason)

    def _arm_in_flight(self, now: float) -> bool:
        """An arm command sent and not answered yet (within ``arm_answer_wait_s``)."""
        return self.commands.arm_in_flight(now, self.cfg.arm_answer_wait_s)

    def _begin_closing(self, now: float, reason: str) -> None:
        self._closing = reason
        self._closing_note = "PX4 accepted the arm command" if self.armed_by_us else ""
        self.commands.drop()
        self.commands.new_round()

    def _run_closing(self, now: float, actions: list[Action]) -> None:
        """Stopping / aborting before the mission: make sure we leave the vehicle disarmed."""
        cfg = self.cfg
        s = self.status
        if not self._stream_stopped and (s is None or is_offboard(s)):
            # keeps PX4's offboard signal (no failsafe) until disarmed, at a thrust PX4's land
            # detector takes for landed (else it refuses the disarm)
            self._idle_setpoint(now, actions, cfg.landed_thrust)
        if not self.armed_by_us and self._arm_in_flight(now):
            self._set_reason(now, f"{self._closing}: waiting up to {cfg.arm_answer_wait_s:g} s for the answer to "
                                  "the arm command in flight (disarming if PX4 armed)")
            return
        armed = self.armed_by_us or (s is not None and s.armed)
        if not armed:
            if not self._closing_note and self.commands.arm_unanswered():
                self._closing_note = (f"no answer to the arm command in flight within {cfg.arm_answer_wait_s:g} s; "
                                      "the status shows the vehicle disarmed")
            self._abort(now, self._closing)
            return
        if s is not None and s.landed_state not in (LandedState.UNDEFINED, LandedState.ON_GROUND):
            # off the ground (PX4 says): not ours to disarm; PX4 lands
            closing, self._closing = self._closing, ""
            self._enter_failsafe(now, f"{closing}; {self._closing_note or 'the vehicle is armed'}, in the air")
            return
        if self.phase is not Phase.DISARM:
            self._set_phase(now, Phase.DISARM, f"{self._closing}; {self._closing_note or 'the vehicle is armed'}: "
                                               "disarming it again")
        disarmed = s is not None and not s.armed and (self.commands.accepted_t is not None or self._seen_armed)
        if disarmed:
            self._closing_note = (self._closing_note or "the vehicle was armed") + ": disarmed it again"
            self._abort(now, self._closing)
            return
        self._command_step(now, actions, "disarm", None,
                           lambda: f"PX4 accepted disarming but the status still shows armed after "
                                   f"{cfg.confirm_timeout_s:g} s")

    def _enter_failsafe(self, now: float, reason: str) -> None:
        self._failsafe_reason = reason
        self.commands.drop()  # whatever was in flight no longer matters; LAND goes out now
        self._set_phase(now, Phase.FAILSAFE, f"{reason}: stopped offboard control, commanding PX4 to LAND")

    @property
    def retry(self) -> int:
        return self.commands.retry

    def _attempt_failed(self, now: float, why: str) -> None:
        delay = self.commands.failed(now)
        if delay is None:
            if self.phase is Phase.FAILSAFE:
                self._finish(now, False, f"{self._failsafe_reason}; gave up commanding LAND after "
                                         f"{self.cfg.max_retries} retries: {why}")
            else:
                what = {Phase.REQUEST_OFFBOARD: "switching to OFFBOARD", Phase.ARM: "arming",
                        Phase.DISARM: "disarming"}.get(self.phase, self.phase.value)
                self._abort(now, f"gave up {what} after {self.cfg.max_retries} retries: {why}")
            return
        self._set_reason(now, f"{why}; retry {self.retry}/{self.cfg.max_retries} in {delay:g} s")

    def _send(self, now: float, actions: list[Action], command: str, mode: str | None = None) -> None:
        token = self.commands.send(now, command)
        req = VehicleCommandRequest(command=command, mode=mode, timeout_s=self.cfg.command_timeout_s)
        actions.append(SendCommand(token, req))

    def _link_problem(self, now: float) -> str:
        if self.status is None:
            return "waiting for the bridge's vehicle status"
        age = now - self.status_t
        if age > self.cfg.status_timeout_s:
            return f"no vehicle status from the bridge for {age:.1f} s"
        if not self.status.link_up:
            return "the bridge reports the MAVLink link to PX4 down"
        return ""

    def _estimate_problem(self, now: float) -> str:
        if self.est is None:
            return self.est_problem or "no estimate yet from the estimator"
        age = now - self.est_t
        if age > self.cfg.estimate_timeout_s:
            return (f"estimate stale: last one {age * 1000:.0f} ms ago "
                    f"(limit {self.cfg.estimate_timeout_s * 1000:.0f} ms)")
        return self.est_problem

    def _setpoints_problem(self, now: float) -> str:
        return self.setpoint_watch.problem(self.status)

    def _stream_unconfirmed(self, now: float) -> str:
        """Before asking for OFFBOARD: "" once the bridge's status shows our idle stream forwarded
        and the vehicle held by us (always "" with a bridge that does not report sources)."""
        assert self._stream_t is not None
        return self.setpoint_watch.unconfirmed(now, self.status, now - self._stream_t, self.cfg.stream_s)

    def _ride_through(self, now: float, actions: list[Action]) -> None:
        """No estimate for a moment in flight: level, at the learnt hover thrust, on the idle grid
        (fresh setpoints: PX4 keeps OFFBOARD), until estimates return or the estimate goes stale."""
        if self._hole_since is None:
            self._hole_since = self.est_t
            self.ride_throughs += 1
            self._set_reason(now, f"no estimate for {(now - self.est_t) * 1000:.0f} ms: holding level at hover thrust "
                                  f"{self.alt.hover_estimate():.3f} (LAND after "
                                  f"{self.cfg.estimate_timeout_s * 1000:.0f} ms)")
        self.roll_sp = self.pitch_sp = 0.0
        self._idle_setpoint(now, actions, self.alt.hover_estimate())

    @property
    def px4_flies(self) -> bool:
        return self.cfg.setpoint_kind == "position"

    def _z_vz(self) -> tuple[float, float] | None:
        """Height and vertical speed (NED) of whoever flies: our estimate, or PX4's local position
        when PX4's own controller flies (it holds its own estimate, not ours)."""
        if self.px4_flies:
            return None if self.lp is None else (self.lp.z_ned_m, self.lp.vz_ned_m_s)
        return None if self.est is None else (self.est.z_ned_m, self.est.vz_ned_m_s)

    def _height(self) -> float:
        zv = self._z_vz()
        if zv is None or self.z_ground is None:
            return 0.0
        return self.z_ground - zv[0]

    def _landed_while_armed(self, now: float) -> bool:
        """PX4 said "on the ground" while the vehicle was still armed, for longer than a heartbeat
        period: the armed bit travels in the 1 Hz HEARTBEAT, the landed state in the 5 Hz
        EXTENDED_SYS_STATE, so right after a disarm in the air a status can still say armed and
        already say landed (PX4 reports landed whenever disarmed)."""
        t = self._landed_armed_since
        return t is not None and self.status_t - t > 1.2 * self.cfg.heartbeat_period_s

    def _landed(self) -> bool:
        if self.status is not None and self.status.landed_state != LandedState.UNDEFINED:
            return self.status.landed_state == LandedState.ON_GROUND
        return self._height() < 0.1

    def _idle_setpoint(self, now: float, actions: list[Action], thrust: float | None = None) -> bool:
        """An idle setpoint (level, ``thrust``, default the idle thrust) when the next slot of a
        fixed grid (``idle_period_s``) is due: the rate is the grid's whatever the jitter of the
        events that call this. After a gap longer than a period the grid restarts at ``now`` (no
        burst to catch up)."""
        period = self.cfg.idle_period_s
        if now < self._idle_next - 1e-3 * period:
            return False
        nxt = self._idle_next + period
        self._idle_next = nxt if nxt > now else now + period
        self.thrust = self.cfg.idle_thrust if thrust is None else thrust
        self.z_sp = self.vz_sp = math.nan
        self._emit_setpoint(now, actions, 0.0, 0.0, self.thrust)
        return True

    def _landed_setpoint(self, now: float, actions: list[Action]) -> None:
        """After ground contact: level, the thrust ramped from where the cascade left it down to
        ``landed_thrust`` over ``thrust_cut_s``, then held there (on the idle grid)."""
        cfg = self.cfg
        t0, th0 = self._cut
        frac = min(1.0, max(0.0, (now - t0) / cfg.thrust_cut_s))
        self._idle_setpoint(now, actions, th0 + (cfg.landed_thrust - th0) * frac)

    def _emit_setpoint(self, now: float, actions: list[Action], roll: float, pitch: float, thrust: float,
                       answers: EstimatorState | None = None) -> None:
        self.setpoints_sent += 1
        if self.first_setpoint_t is None and self.phase is Phase.STREAM:
            self.first_setpoint_t = now
        q = euler_to_quat(roll, pitch, self.yaw_sp)
        if answers is None:
            actions.append(SendSetpoint(q, thrust))
        else:
            actions.append(SendSetpoint(q, thrust, answers.t_us, answers.imu_rx_us, answers.imu_pub_us,
                                        answers.pub_us))

    def _publish(self, now: float, actions: list[Action], force: bool = False) -> None:
        key = (self.phase, self.reason, self.retry, self.runner.index, self.done)
        if force or key != self._last_pub_key or now - self._last_pub_t >= self.cfg.status_period_s:
            self._last_pub_key = key
            self._last_pub_t = now
            actions.append(PublishStatus(self.status_message()))

    # --- the state machine ------------------------------------------------------------------

    def _advance(self, now: float, actions: list[Action]) -> list[Action]:
        if not self.done:
            self._step(now, actions)
        self._publish(now, actions)
        return actions

    def _step(self, now: float, actions: list[Action]) -> None:
        """One step: what the vehicle did by itself, the flight's failsafe triggers, then the
        phase's own handler (``_PHASES``)."""
        if self._closing:
            self._run_closing(now, actions)
            return
        link = self._link_problem(now)
        est = self._estimate_problem(now)
        flying = self.phase in FLIGHT or (self.phase in PRE_ARM and self.armed_by_us)
        if self._vehicle_acted(now, link, flying):
            return
        if flying:
            self._failsafe_triggers(now, actions, link, est)
        if self.phase in (Phase.STREAM, Phase.REQUEST_OFFBOARD, Phase.ARM) and not self.armed_by_us and (link or est):
            back = Phase.WAIT_LINK if link else Phase.WAIT_ESTIMATE
            self._set_phase(now, back, f"{link or est}; stopped streaming before arming")
            return
        handler = self._PHASES.get(self.phase)
        if handler is not None:
            handler(self, now, actions, link, est)

    def _vehicle_acted(self, now: float, link: str, flying: bool) -> bool:
        """What the vehicle did by itself while we command it (``flying``: armed by us, or in
        flight): disarmed, or left OFFBOARD. True when that ends this step."""
        s = self.status
        if not ((flying or self.phase is Phase.DISARM) and s is not None and not link):
            return False
        if self._seen_armed and not s.armed:
            # PX4 reports "on the ground" whenever it is disarmed: only what it said while still
            # armed (or our own height) tells a landing from a disarm in the air
            if self.phase in (Phase.LAND, Phase.DISARM) and (self.phase is Phase.DISARM or self._height() < 1.0
                                                              or self._landed_while_armed(now)):
                self.touchdown_t = self.touchdown_t or now
                self._set_phase(now, Phase.DONE, self._done_reason())
                self._finish(now, not self.runner.failure, self._done_reason())
            else:
                on_ground = self._landed_while_armed(now) or (self.z_ground is not None and self._height() < 0.3)
                where = "on the ground" if on_ground or self.z_ground is None else "in flight"
                self._abort(now, f"PX4 disarmed the vehicle {where} (mode {mode_name(s)}); "
                                 "stopped commanding, will not re-arm")
            return True
        if not is_offboard(s) and not (self.px4_flies and self.phase is Phase.LAND and is_landing(s)):
            fs = " (PX4 failsafe)" if s.failsafe else ""
            if self.phase is not Phase.DISARM:
                self._abort(now, f"vehicle left OFFBOARD by itself: now {mode_name(s)}{fs}; stopped commanding, "
                                 "will not re-enter OFFBOARD or re-arm")
                return True
            if not self._stream_stopped:
                self._stream_stopped = True
                self._set_reason(now, f"on the ground; vehicle left OFFBOARD by itself (now {mode_name(s)}"
                                      f"{fs}): waiting for it to disarm")
        return False

    def _failsafe_triggers(self, now: float, actions: list[Action], link: str, est: str) -> None:
        """Armed: what ends our control (FAILSAFE: PX4 lands), or a short estimate hole ridden through."""
        cfg = self.cfg
        if link:
            self._enter_failsafe(now, f"link lost while armed ({link})")
        elif est:
            self._enter_failsafe(now, f"{est} while armed")
        elif refused := self._setpoints_problem(now):
            self._enter_failsafe(now, f"{refused} while armed")
        elif self.phase is Phase.LAND and now - self.phase_t > cfg.land_timeout_s:
            self._enter_failsafe(now, f"landing took longer than {cfg.land_timeout_s:g} s")
        elif self.phase in FLIGHT and not self.px4_flies and now - self.est_t > cfg.ride_through_after_s:
            self._ride_through(now, actions)

    # --- the phase table: one handler per phase (now, actions, link problem, estimate problem) ---

    def _on_wait_link(self, now: float, actions: list[Action], link: str, est: str) -> None:
        s = self.status
        if link:
            self._set_reason(now, link)
            self._check_start_timeout(now)
        elif s is not None and s.armed:
            self._abort(now, f"the vehicle is already armed (mode {mode_name(s)}); the controller only "
                             "starts from disarmed on the ground")
        else:
            self._set_phase(now, Phase.WAIT_ESTIMATE, "link up; waiting for a fresh, healthy estimate")
            self._step(now, actions)

    def _on_wait_estimate(self, now: float, actions: list[Action], link: str, est: str) -> None:
        cfg = self.cfg
        if link:
            self._set_phase(now, Phase.WAIT_LINK, link)
        elif est:
            self._set_reason(now, f"waiting for the estimate: {est}")
            self._check_start_timeout(now)
        elif wait := self._not_ready(now):
            if wait[0] != self._wait_kind:
                self._wait_kind = wait[0]
                self._set_reason(now, wait[1])
            self._check_start_timeout(now)
        else:
            self._wait_kind = ""
            self._stream_t = now
            self._stream_count = 0
            if cfg.yaw_rad is None and self.px4_yaw is not None:
                self.yaw_sp = self.px4_yaw
            self._set_phase(now, Phase.STREAM, f"streaming idle setpoints for {cfg.stream_s:g} s before "
                                               "asking for OFFBOARD")
            self._step(now, actions)

    def _on_stream(self, now: float, actions: list[Action], link: str, est: str) -> None:
        cfg = self.cfg
        if self._idle_setpoint(now, actions):
            self._stream_count += 1
        assert self._stream_t is not None
        if now - self._stream_t >= cfg.stream_s and self._stream_count >= cfg.min_stream_setpoints:
            if unheard := self._stream_unconfirmed(now):
                self._set_reason(now, unheard)
                self._check_start_timeout(now)
            else:
                self._set_phase(now, Phase.REQUEST_OFFBOARD, "asking PX4 for OFFBOARD")
                self._step(now, actions)

    def _on_request_offboard(self, now: float, actions: list[Action], link: str, est: str) -> None:
        s = self.status
        self._idle_setpoint(now, actions)
        if is_offboard(s) and self.commands.pending is None:
            self._set_phase(now, Phase.ARM, "in OFFBOARD; arming")
            self._step(now, actions)
        else:
            self._command_step(now, actions, "set_mode", "OFFBOARD",
                               lambda: f"PX4 accepted OFFBOARD but the status still shows {mode_name(s)} after "
                                       f"{self.cfg.confirm_timeout_s:g} s")

    def _on_arm(self, now: float, actions: list[Action], link: str, est: str) -> None:
        cfg = self.cfg
        s = self.status
        self._idle_setpoint(now, actions)
        if not is_offboard(s) and not self.armed_by_us:
            self._offboard_losses += 1
            if self._offboard_losses > cfg.max_retries:
                self._abort(now, f"PX4 keeps leaving OFFBOARD before arming (now {mode_name(s)})")
            else:
                self._set_phase(now, Phase.REQUEST_OFFBOARD,
                                f"PX4 left OFFBOARD before arming (now {mode_name(s)}); asking again")
        elif s is not None and s.armed and is_offboard(s) and self.armed_by_us and self.commands.pending is None:
            settle = self._alt_reset_t + cfg.alt_settle_s - now
            if settle > 0:  # idle on the ground meanwhile (PX4 auto-disarms only after COM_DISARM_PRFLT)
                self._set_reason(now, f"armed in OFFBOARD; taking off in {settle:.1f} s, once the altimeter has "
                                      "settled (PX4 recalibrated its barometer)")
            else:
                self._start_mission(now)
        else:
            self._command_step(now, actions, "arm", None,
                               lambda: f"PX4 accepted arming but the status still shows disarmed after "
                                       f"{cfg.confirm_timeout_s:g} s")

    def _on_mission(self, now: float, actions: list[Action], link: str, est: str) -> None:
        self._mission_progress(now)

    def _on_land(self, now: float, actions: list[Action], link: str, est: str) -> None:
        if self.px4_flies:
            self._px4_lands(now, actions)
        else:
            self._touchdown_check(now)

    def _on_disarm(self, now: float, actions: list[Action], link: str, est: str) -> None:
        cfg = self.cfg
        s = self.status
        if (not self._stream_stopped and self.est is not None and not est and self.touchdown_t is not None
                and self.est.vz_ned_m_s > cfg.fall_vz_m_s and not (s is not None and not s.armed)):
            # falling: the contact was not the ground; fly the descent again
            self.touchdown_t = None
            self.alt.reset(self.est.vz_ned_m_s)
            self.touchdown.reset()
            self._set_phase(now, Phase.LAND, f"descending at {self.est.vz_ned_m_s:.2f} m/s after the thrust cut: "
                                             "that was no touchdown; landing again under control")
            return
        if not self._stream_stopped:
            if self.touchdown_t is not None:
                self._landed_setpoint(now, actions)
            else:
                self._idle_setpoint(now, actions, cfg.landed_thrust)
        if s is not None and not s.armed and not link:
            self._set_phase(now, Phase.DONE, self._done_reason())
            self._finish(now, not self.runner.failure, self._done_reason())
        elif (s is not None and s.landed_state not in (LandedState.UNDEFINED, LandedState.ON_GROUND)
              and self.retry == 0 and self.commands.pending is None and now - self.phase_t < cfg.land_detect_wait_s):
            # PX4 refuses to disarm until its own land detector agrees ("Disarming denied: not
            # landed"); idle thrust on the ground lets it conclude, usually within a few seconds
            self._set_reason(now, f"touchdown; waiting up to {cfg.land_detect_wait_s:g} s for PX4's land "
                                  "detector before disarming")
        else:
            self._command_step(now, actions, "disarm", None,
                               lambda: f"PX4 accepted disarming but the status still shows armed after "
                                       f"{cfg.confirm_timeout_s:g} s")

    def _on_failsafe(self, now: float, actions: list[Action], link: str, est: str) -> None:
        self._run_failsafe(now, actions)

    _PHASES = {
        Phase.WAIT_LINK: _on_wait_link, Phase.WAIT_ESTIMATE: _on_wait_estimate, Phase.STREAM: _on_stream,
        Phase.REQUEST_OFFBOARD: _on_request_offboard, Phase.ARM: _on_arm, Phase.MISSION: _on_mission,
        Phase.LAND: _on_land, Phase.DISARM: _on_disarm, Phase.FAILSAFE: _on_failsafe,
    }  # DONE and ABORTED: nothing to do

    def _not_ready(self, now: float) -> tuple[str, str] | None:
        """Reasons to hold the stream back a little: PX4's pre-arm checks not passing yet (or, when
        the autopilot does not report them, PX4 still in its first seconds), heartbeat alignment."""
        cfg = self.cfg
        assert self.est is not None
        prearm = self.status.prearm_ok if self.status is not None else None
        if prearm is False and self.status.nav_state_name != "OFFBOARD":
            # SYS_STATUS' MAV_SYS_STATUS_PREARM_CHECK: PX4 would refuse to arm now. (In OFFBOARD
            # it is False until our stream gives the offboard signal, so it cannot gate that.)
            if self._prearm_wait_t is None:
                self._prearm_wait_t = now
            if now - self._prearm_wait_t < cfg.prearm_wait_max_s:
                return "prearm", "waiting for PX4's pre-arm checks to pass (SYS_STATUS: not ready to arm)"
        else:
            self._prearm_wait_t = None
        uptime = self.est.t_us * 1e-6 + (now - self.est_t)  # estimate t_us is PX4's boot clock
        if prearm is None and cfg.min_px4_uptime_s > 0 and uptime < cfg.min_px4_uptime_s:
            return "boot", (f"waiting for PX4 to finish booting (up {uptime:.1f} s; PX4 refuses arming for about "
                            f"its first {cfg.min_px4_uptime_s:g} s: heading estimate not stable)")
        if cfg.heartbeat_lead_s > 0 and self._hb_t is not None and now - self._hb_t < 3 * cfg.heartbeat_period_s:
            period = cfg.heartbeat_period_s
            n = math.ceil((now + cfg.stream_s + cfg.heartbeat_lead_s - self._hb_t) / period)
            start = self._hb_t + n * period - cfg.heartbeat_lead_s - cfg.stream_s
            if start - now > cfg.idle_period_s:
                return "heartbeat", (f"timing the stream so that OFFBOARD is requested {cfg.heartbeat_lead_s:g} s "
                                     "before PX4's next heartbeat (it confirms the mode)")
        return None

    def _check_start_timeout(self, now: float) -> None:
        if self.cfg.start_timeout_s > 0 and self.t_start is not None and now - self.t_start > self.cfg.start_timeout_s:
            self._abort(now, f"not ready after {self.cfg.start_timeout_s:g} s: {self.reason}")

    def _command_step(self, now: float, actions: list[Action], command: str, mode: str | None, unconfirmed) -> None:
        """Send the phase's command when due; an accepted one must be confirmed in the status."""
        ch = self.commands
        if ch.pending is not None:
            if ch.overdue(now):
                cmd = ch.pending.command
                ch.drop()
                self._attempt_failed(now, describe_refusal(cmd, None, "no reply from the bridge's command query", []))
            return
        if ch.accepted_t is not None:
            if ch.unconfirmed_for_too_long(now, self.cfg.confirm_timeout_s):
                self._attempt_failed(now, unconfirmed())
            return
        if ch.due(now):
            self._send(now, actions, command, mode)

    def _run_failsafe(self, now: float, actions: list[Action]) -> None:
        """Command LAND while the status still shows OFFBOARD; done once it shows PX4 landing, any
        other mode (PX4 or the pilot has control: never override them) or the vehicle disarmed."""
        cfg = self.cfg
        s = self.status
        fs = self._failsafe_reason
        if s is not None and s.link_up and now - self.status_t <= cfg.status_timeout_s:
            if self._seen_armed and not s.armed:
                if self._px4_landing_since is not None and (self._landed_while_armed(now) or self._height() < 1.0):
                    self._finish(now, False, f"{fs}; {self._px4_landing_how}; landed and disarmed")
                else:
                    self._finish(now, False, f"{fs}; PX4 disarmed the vehicle (mode {mode_name(s)})")
                return
            if is_landing(s):
                # our LAND accepted, or in flight and the status already shows it taken (the
                # heartbeat can come before the bridge's answer). Nothing more to command: watch
                # PX4 land (up to failsafe_watch_s) so that the outcome is known and reported
                if self._px4_landing_since is None:
                    pending = self.commands.pending
                    ours = self._land_accepted or (pending is not None and pending.command == "land")
                    how = "PX4 accepted LAND and lands by itself" if ours else "PX4 is landing by itself"
                    self._px4_landing_since = now
                    self._px4_landing_how = f"{how} (mode {mode_name(s)})"
                    self.commands.drop()
                if cfg.failsafe_watch_s <= 0 or now - self._px4_landing_since > cfg.failsafe_watch_s:
                    tail = "" if cfg.failsafe_watch_s <= 0 else f"; still armed after {cfg.failsafe_watch_s:g} s"
                    self._finish(now, False, f"{fs}; {self._px4_landing_how}{tail}")
                else:
                    self._set_reason(now, f"{fs}; {self._px4_landing_how}; watching until it disarms")
                return
            if not is_offboard(s):
                self._finish(now, False, f"{fs}; PX4/pilot has control (mode {mode_name(s)}): stopped commanding")
                return
        elif self.commands.unconfirmed_for_too_long(now, cfg.confirm_timeout_s):
            # no status to confirm it with: do not send LAND again blindly (the pilot may have taken over)
            self._finish(now, False, f"{fs}; PX4 accepted LAND, not confirmed: no vehicle status for "
                                     f"{now - self.status_t:.1f} s")
            return
        self._command_step(now, actions, "land", None,
                           lambda: f"PX4 accepted LAND but the status still shows {mode_name(s)} after "
                                   f"{cfg.confirm_timeout_s:g} s")

    def _done_reason(self) -> str:
        if self.runner.failure:
            return f"landed and disarmed, but the mission failed: {self.runner.failure}"
        return f"mission '{self.mission.name}' complete: landed and disarmed"

    # --- the mission ------------------------------------------------------------------------

    def _start_mission(self, now: float) -> None:
        assert self.est is not None
        zv = self._z_vz()
        if zv is None:  # PX4 flies but its local position is not valid: nothing to hold
            self._abort(now, "PX4's local position is not valid: PX4's position controller cannot fly the mission")
            return
        self.z_ground = zv[0]
        self.takeoff_t = now
        self.alt.reset(self.est.vz_ned_m_s)
        self.hold.reset(self.lp.x_ned_m if self.lp else None, self.lp.y_ned_m if self.lp else None)
        self._set_phase(now, Phase.MISSION, "armed in OFFBOARD; flying the mission")
        self._enter_step(now, 0)

    def _enter_step(self, now: float, index: int) -> None:
        step = self.runner.enter(now, index, self._height())
        # the status published with the step change carries the step's setpoint, not the last one
        target = self.runner.target_m()
        if step.kind == "land" or target is None or self.z_ground is None:
            self.z_sp = math.nan
        else:
            self.z_sp = self.z_ground - target
        if step.kind == "land":
            if self.px4_flies:
                self._set_phase(now, Phase.LAND, "landing: PX4's LAND mode lands the vehicle")
            else:
                self._set_phase(now, Phase.LAND, f"landing: descending at {self.cfg.land_speed_m_s:g} m/s")
            self.touchdown.reset()
            return
        self._set_reason(now, f"step {index + 1}/{len(self.mission.steps)}: {step.name}")

    def _mission_progress(self, now: float) -> None:
        zv = self._z_vz()
        if zv is None or self.runner.index < 0:
            return
        nxt = self.runner.next_index(now, self._height(), zv[1])
        if nxt is not None:
            self._enter_step(now, nxt)

    def _touchdown_check(self, now: float) -> None:
        """Ground contact (touchdown.py); then DISARM: the thrust goes down so that PX4's land
        detector concludes."""
        if self.est is None:
            return
        cfg = self.cfg
        s = self.status
        td = self.touchdown.update(now, self.est.vz_ned_m_s, self._height(), self.thrust, self.alt.hover,
                                   px4_on_ground=s is not None and s.landed_state == LandedState.ON_GROUND)
        if td is not None:
            self.touchdown_t = now
            self.touchdown_vz = td.vz_ned_m_s
            self._cut = (now, self.thrust if math.isfinite(self.thrust) else cfg.landed_thrust)
            self._set_phase(now, Phase.DISARM, f"touchdown ({td.how}); thrust down to {cfg.landed_thrust:g} for PX4's "
                                               "land detector, then disarming")

    def _fly_position(self, now: float, actions: list[Action]) -> None:
        """PX4 flies: the step's altitude on PX4's own local position, x/y held where it armed."""
        assert self.z_ground is not None and self.lp is not None
        target = self.runner.target_m()
        if target is None:
            return
        self.z_sp = self.z_ground - target
        self.vz_sp = self.thrust = math.nan
        x0, y0 = self.hold.x_sp, self.hold.y_sp
        if x0 is None or y0 is None:
            x0, y0 = self.lp.x_ned_m, self.lp.y_ned_m
            self.hold.x_sp, self.hold.y_sp = x0, y0
        self.setpoints_sent += 1
        actions.append(SendPositionSetpoint(x0, y0, self.z_sp, self.yaw_sp))

    def _px4_lands(self, now: float, actions: list[Action]) -> None:
        """PX4 flies and lands: command LAND until PX4 is landing; it disarms by itself on the ground
        (the disarm is seen in the status: DONE)."""
        s = self.status
        if s is not None and is_landing(s):
            self._set_reason(now, f"PX4 is landing (mode {mode_name(s)}); waiting for it to disarm")
            if self.touchdown_t is None and s.landed_state == LandedState.ON_GROUND:
                self.touchdown_t = now
            return
        self._command_step(now, actions, "land", None,
                           lambda: f"PX4 accepted LAND but the status still shows {mode_name(s)} after "
                                   f"{self.cfg.confirm_timeout_s:g} s")

    def _fly(self, est: EstimatorState, dt: float, now: float, actions: list[Action]) -> None:
        assert self.z_ground is not None
        landed = self._landed()
        if self.phase is Phase.LAND:
            speed = self.cfg.land_speed_m_s if self._height() > self.cfg.slow_height_m else self.cfg.touchdown_speed_m_s
            self.z_sp = math.nan
            out = self.alt.update(None, est.z_ned_m, est.vz_ned_m_s, est.roll_rad, est.pitch_rad, dt,
                                  landed=landed, vz_sp_override_ned_m_s=speed)
        else:
            target = self.runner.target_m()
            assert target is not None
            self.z_sp = self.z_ground - target
            out = self.alt.update(self.z_sp, est.z_ned_m, est.vz_ned_m_s, est.roll_rad, est.pitch_rad, dt,
                                  landed=landed)
        self.vz_sp = out.vz_sp_ned_m_s
        self.thrust = out.thrust
        lp_fresh = self.lp is not None and now - self.lp_t <= self.cfg.position_timeout_s
        if not (self.mission.position_hold and lp_fresh and not landed):
            self.roll_sp = self.pitch_sp = 0.0
        # on a grid of IMU time: a slot is taken by the first estimate within half a period of it, so
        # an IMU at max_setpoint_hz (jitter and all) has every estimate answered, a faster one every n-th
        period = 1e6 / self.cfg.max_setpoint_hz
        due, t = self._sp_due_us, est.t_us
        if due is not None and due - 2 * period <= t < due - period / 2:
            self.estimates_not_answered += 1
            return
        self._sp_due_us = due + period if due is not None and abs(t - due) < period else t + period
        self._emit_setpoint(now, actions, self.roll_sp, self.pitch_sp, out.thrust, est)
