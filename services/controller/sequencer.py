"""The offboard sequencer: an explicit state machine, pure (no I/O, no clock of its own).

It consumes events (vehicle status, status texts, estimates, local position, command results,
time ticks; ``now`` is always an argument, monotonic seconds) and returns actions (send this
setpoint, send this command request, publish this status). The shell (``app.py``) or a batch
simulation (``harness/simflight.py``) carries the actions out, so the same code flies in both
and is testable against a scripted status stream.

Phases::

    WAIT_LINK -> WAIT_ESTIMATE -> STREAM -> REQUEST_OFFBOARD -> ARM -> MISSION -> LAND -> DISARM -> DONE
                                                                          \\        \\
                                                                       FAILSAFE   ABORTED   (terminal)

- WAIT_LINK: a fresh VehicleStatus with ``link_up`` (and the vehicle disarmed).
- WAIT_ESTIMATE: a fresh (by local receive time) and healthy estimate, and PX4 ready (readiness.py).
- STREAM: idle setpoints (level, idle thrust) for at least ``stream_s``: PX4 only accepts
  OFFBOARD / arming while the offboard signal is present.
- REQUEST_OFFBOARD: ``set_mode OFFBOARD`` through the bridge's query, then confirmed in the status.
- ARM: ``arm``, then confirmed in the status.
- MISSION: the mission steps (take off, hold, altitude steps), flown by the pilot (pilot.py).
- LAND: the pilot lands: our controlled descent to ground contact, or PX4's LAND.
- DISARM: ``disarm`` (or PX4 disarming by itself after landing), confirmed in the status.
- FAILSAFE: estimate stale or unhealthy, or the link lost, while armed (or the controller is
  stopping in flight): stop offboard control and command PX4 to LAND (closing.py).
- ABORTED: the vehicle left OFFBOARD or disarmed by itself (pilot or PX4 failsafe): stop
  commanding, never re-arm or re-enter OFFBOARD. Also: retries exhausted, start timeout, stop
  before the mission. An arm command still in flight when stopping or aborting is waited for
  (``arm_answer_wait_s``); if PX4 accepted it, the vehicle is disarmed again first (closing.py).

Every failed command or confirmation is retried with exponential backoff up to
``max_retries``; the reason says what PX4 said ("PX4 refused arming: Preflight Fail: heading
estimate not stable; retry 2/5 in 1 s").

This module is the phase table: the handlers, the transitions, the mission's steps. Its parts:
``inputs.py`` (what came in, how fresh), ``pacing.py`` (when to send), ``pilot.py`` (who flies),
``closing.py`` (letting go), ``readiness.py`` (PX4 ready for the stream), ``outputs.py`` (what is
commanded), ``command_channel.py``, ``setpoint_watch.py``, ``touchdown.py``, ``mission_runner.py``.
"""

from __future__ import annotations

import math

from schemas.enums import LandedState
from schemas.messages import (
    ControllerStatus,
    EstimatorState,
    LocalPosition,
    Px4Attitude,
    VehicleCommandRequest,
    VehicleCommandResult,
    VehicleStatus,
)
from services.controller.actions import Action, PublishStatus, SendCommand
from services.controller.altitude import AltitudeController, AltitudeGains
from services.controller.closing import (
    Abort,
    Closing,
    Command,
    Effect,
    EnterDisarm,
    EnterFailsafe,
    EnvelopeWatch,
    Failsafe,
    Finish,
    Say,
)
from services.controller.command_channel import CommandChannel
from services.controller.estimate_watch import AttitudeCrossCheck
from services.controller.horizontal import HorizontalGains, HorizontalHold
from services.controller.inputs import Inputs
from services.controller.mission import Mission, MissionResult
from services.controller.mission_runner import MissionRunner
from services.controller.outputs import Outputs
from services.controller.pacing import IdleGrid, ImuGrid, StatusPacer
from services.controller.phases import FLIGHT, PRE_ARM, Phase
from services.controller.pilot import make_pilot
from services.controller.readiness import Readiness
from services.controller.sequencer_config import SequencerConfig
from services.controller.setpoint_watch import SetpointWatch
from services.controller.touchdown import Touchdown, TouchdownDetector
from services.controller.vehicle_view import (
    describe_refusal,
    describe_unconfirmed,
    is_landing,
    is_offboard,
    mode_name,
)

__all__ = ["FLIGHT", "PRE_ARM", "Phase", "Sequencer"]


def _reads(part: str, *names: str) -> tuple[property, ...]:
    """Attributes of a part, readable (not writable) on the sequencer where the shells, the batch
    flight and the tests read them."""
    return tuple(property(lambda self, n=n: getattr(getattr(self, part), n)) for n in names)


class Sequencer:
    """The state machine. Call the ``on_*`` methods, :meth:`tick` and :meth:`stop`."""

    def __init__(
        self,
        mission: Mission,
        config: SequencerConfig | None = None,
        gains: AltitudeGains | None = None,
        horizontal: HorizontalGains | None = None,
        source: str = "",
    ) -> None:
        self.cfg = c = config or SequencerConfig()
        self.source = source  # the name our setpoints carry (AttitudeSetpoint.source)
        c.validate()
        self.mission = mission
        self.phase = Phase.WAIT_LINK
        self.reason = "waiting for the bridge's vehicle status"
        self.done = False
        self.success = False
        self.t_start: float | None = None
        self.phase_t = 0.0
        self.timeline: list[tuple[float, str, str]] = []
        # the parts
        self.inputs = Inputs(c.estimate_timeout_s, c.status_timeout_s, c.heartbeat_period_s)
        self.commands = CommandChannel(c.command_timeout_s, c.answer_grace_s, c.backoff_s, c.backoff_max_s,
                                       c.max_retries)
        self.setpoint_watch = SetpointWatch(source, c.setpoint_watch_s)
        self.readiness = Readiness(c)
        self.idle_grid = IdleGrid(c.idle_period_s)
        self.flight_grid = ImuGrid(c.max_setpoint_hz)
        self.status_pacer = StatusPacer(c.status_period_s)
        self.out = Outputs(0.0 if c.yaw_rad is None else c.yaw_rad)
        self.alt = AltitudeController(gains)
        self.hold = HorizontalHold(horizontal or HorizontalGains())
        self.runner = MissionRunner(mission, c.settle_s)  # the steps: which, since when, settled
        self.touchdown = TouchdownDetector(c.slow_height_m, c.still_vz_m_s, c.still_s, c.contact_thrust_margin,
                                           c.touchdown_vz_m_s)
        self.pilot = make_pilot(c, mission, self.alt, self.hold, self.runner, self.inputs, self.out,
                                self.touchdown, self.flight_grid)
        self.failsafe = Failsafe(c.status_timeout_s, c.confirm_timeout_s, c.failsafe_watch_s)
        self.closing = Closing(c.arm_answer_wait_s)
        self.envelope = EnvelopeWatch(c.envelope_min_thrust_to_weight, c.envelope_saturation_s)
        self.attitude_check = AttitudeCrossCheck(math.radians(c.attitude_disagree_deg), c.attitude_disagree_s)
        # the sequence
        self._wait_kind = ""  # the readiness wait last said
        self._offboard_losses = 0
        self._stream_t: float | None = None
        self._stream_count = 0
        self._stream_stopped = False
        self.first_setpoint_t: float | None = None
        self.armed_t: float | None = None  # arm accepted
        self.armed_by_us = False
        self._seen_armed = False  # the status has shown the vehicle armed by us
        self.takeoff_t: float | None = None
        self.touchdown_t: float | None = None
        self.touchdown_vz: float | None = None  # peak estimated descent speed in the last second before touchdown
        self._cut = (0.0, 0.0)  # thrust cut after ground contact: (started at, from thrust)

    # the parts' state, where it is read
    status, status_t, est, est_t, est_problem, lp, lp_t, px4_yaw, texts = _reads(
        "inputs", "status", "status_t", "est", "est_t", "est_problem", "lp", "lp_t", "px4_yaw", "texts")
    estimates_dropped, positions_dropped, ride_throughs, longest_hole_s, own_stalls, longest_own_stall_s = _reads(
        "inputs", "estimates_dropped", "positions_dropped", "ride_throughs", "longest_hole_s", "own_stalls",
        "longest_own_stall_s")
    z_sp, vz_sp, thrust, roll_sp, pitch_sp, yaw_sp, setpoints_sent = _reads(
        "out", "z_sp", "vz_sp", "thrust", "roll_sp", "pitch_sp", "yaw_sp", "setpoints_sent")
    (estimates_not_answered,) = _reads("flight_grid", "not_answered")
    (z_ground,) = _reads("pilot", "z_ground")

    @property
    def px4_flies(self) -> bool:
        """PX4's position controller flies (for readers; the phase table asks its pilot instead)."""
        return self.cfg.setpoint_kind == "position"

    @property
    def retry(self) -> int:
        return self.commands.retry

    # --- public API -------------------------------------------------------------------------

    def on_status(self, status: VehicleStatus, now: float) -> list[Action]:
        self._begin(now)
        self.inputs.on_status(status, now)
        if status.armed and self.armed_by_us:
            self._seen_armed = True
        self.setpoint_watch.on_status(now, status, self.out.setpoints_sent)
        return self._advance(now, [])

    def on_text(self, text: str, now: float) -> list[Action]:
        self._begin(now)
        self.inputs.on_text(text, now)
        return self._advance(now, [])

    def on_px4_yaw(self, yaw_rad: float, now: float) -> list[Action]:
        self.inputs.on_px4_yaw(yaw_rad)
        return []

    def on_px4_attitude(self, att: Px4Attitude, now: float) -> list[Action]:
        """PX4's attitude: its heading (to hold), its roll and pitch (to check ours against)."""
        self.inputs.on_px4_yaw(att.yaw_rad)
        self.attitude_check.px4(now, att.roll_rad, att.pitch_rad)
        if self.pilot.tilt_offset is not None:
            self.pilot.tilt_offset.px4(att.t_us, att.roll_rad, att.pitch_rad)
        return []

    def on_local_position(self, lp: LocalPosition, now: float) -> list[Action]:
        self._begin(now)
        dt = self.inputs.take_local_position(lp, now, with_z=self.pilot.needs_local_z)
        if dt is None:
            return []
        actions: list[Action] = []
        if self.pilot.on_local_position(now, dt, self.phase, actions):
            return self._advance(now, actions)
        return actions

    def on_estimate(self, est: EstimatorState, now: float) -> list[Action]:
        self._begin(now)
        if self.inputs.drop_if_old(est, reboot_possible=self.phase in (Phase.WAIT_LINK, Phase.WAIT_ESTIMATE)):
            return []  # no setpoint from an old sample
        taken = self.inputs.take_estimate(est, now)
        if taken is None:  # not finite
            return self._advance(now, [])
        dt, hole_s = taken
        if hole_s is not None and self.phase in FLIGHT:
            self._set_reason(now, f"estimates back after a {hole_s * 1000:.0f} ms hole: flying on")
        actions: list[Action] = []
        self._advance(now, actions)
        if not self.inputs.est_problem and self.phase in FLIGHT and self.pilot.fly(est, dt, now, self.phase, actions):
            self._advance(now, actions)
        return actions

    def on_command_result(self, token: int, result: VehicleCommandResult | None, error: str,
                          now: float) -> list[Action]:
        self._begin(now)
        ok = result is not None and result.ok
        actions: list[Action] = []
        answered = self.commands.answered(token)
        if self.commands.is_arm(token):
            self.closing.arm_answered(ok, result)
            if ok:
                # the vehicle is armed whatever we wait for now: from here on, loss of the estimate
                # or of the link is a failsafe
                self.armed_t = self.armed_t if self.armed_t is not None else now
                self.armed_by_us = True
                if self.done and self.phase is Phase.ABORTED and not self._seen_armed:
                    # an answer later than we waited for: the vehicle is armed on the ground with
                    # nobody in control; disarm it (once; we are done)
                    self._set_reason(now, f"{self.reason}; PX4 accepted a late arm command: disarming")
                    self._send(now, actions, "disarm")
                    self.commands.drop()
        if answered is None:
            return self._advance(now, actions)  # an answer to a command we no longer wait for
        command, sent_t = answered.command, answered.sent_t
        phase_command = {Phase.REQUEST_OFFBOARD: "set_mode", Phase.ARM: "arm", Phase.DISARM: "disarm",
                         Phase.FAILSAFE: "land", Phase.LAND: self.pilot.land_command}.get(self.phase)
        if command == phase_command and not self.done and not (self.closing.active and command != "disarm"):
            if ok:
                self.commands.accepted(now)
                self.failsafe.accepted(command)
            else:
                texts = self.inputs.texts_about(command, sent_t)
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
        if not self.inputs.resumed_after_stall(stalled_s):
            return []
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
        if p in FLIGHT or p is Phase.FAILSAFE:
            # once PX4 is seen landing it lands by itself: a stopping controller has nothing left to
            # do, and no reason to hold its launcher for the watch (stopping within a second, not 8)
            self.failsafe.watch_s = 0.0
        if self.closing.active:
            pass  # already making sure the vehicle is left disarmed
        elif p in FLIGHT:
            self._enter_failsafe(now, f"controller stopping ({reason}) while armed")
            self._run_failsafe(now, actions)
        elif p is Phase.DISARM:
            self._set_reason(now, f"controller stopping ({reason}) after touchdown: disarming first")
        elif p in PRE_ARM:
            why = f"controller stopped ({reason}) during {p.value}"
            if self.armed_by_us or self._arm_in_flight(now):
                self.closing.begin(why, self.armed_by_us, self.commands)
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
        s, out, z_ground = self.inputs.status, self.out, self.pilot.z_ground
        alt_sp = north_sp = east_sp = math.nan
        if math.isfinite(out.z_sp) and z_ground is not None:
            alt_sp = z_ground - out.z_sp
        if self.mission.position_hold and self.phase in FLIGHT and self.runner.index >= 0:
            north_sp, east_sp = self.runner.target_north_east_m()
        return ControllerStatus(
            t_us=now_t_us, phase=self.phase.value, reason=self.reason, retry=self.retry,
            max_retries=self.cfg.max_retries, mission_step=self.runner.index,
            mission_step_name=step.name if step else "", z_setpoint_ned_m=out.z_sp,
            vz_setpoint_ned_m_s=out.vz_sp, thrust=out.thrust, hover_thrust=self.alt.hover,
            altitude_setpoint_m=alt_sp, north_setpoint_m=north_sp, east_setpoint_m=east_sp,
            horizontal_source=self.pilot.horizontal_source, setpoint_kind=self.cfg.setpoint_kind,
            nav_state_name=mode_name(s), armed=bool(s and s.armed), done=self.done, success=self.success,
        )

    # --- transitions ------------------------------------------------------------------------

    def _begin(self, now: float) -> None:
        if self.t_start is None:
            self.t_start = now
            self.phase_t = now
            self.timeline.append((now, self.phase.value, self.reason))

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
        if not self.closing.active and self.phase in PRE_ARM and self._arm_in_flight(now):
            # PX4 may still arm: find out (bounded) before letting go, and disarm if it did
            self.closing.begin(reason, self.armed_by_us, self.commands)
            return
        if self.closing.active:
            reason = self.closing.final_reason(reason, self.armed_by_us)
        self.commands.drop()
        self._set_phase(now, Phase.ABORTED, reason)
        self._finish(now, False, reason)

    def _arm_in_flight(self, now: float) -> bool:
        """An arm command sent and not answered yet (within ``arm_answer_wait_s``)."""
        return self.commands.arm_in_flight(now, self.cfg.arm_answer_wait_s)

    def _run_closing(self, now: float, actions: list[Action]) -> None:
        """Stopping / aborting before the mission: make sure we leave the vehicle disarmed."""
        s = self.inputs.status
        if not self._stream_stopped and (s is None or is_offboard(s)):
            # keeps PX4's offboard signal (no failsafe) until disarmed, at a thrust PX4's land
            # detector takes for landed (else it refuses the disarm)
            self._idle_setpoint(now, actions, self.cfg.landed_thrust)
        for effect in self.closing.step(now, s, self.armed_by_us, self._seen_armed, self.commands,
                                        in_disarm=self.phase is Phase.DISARM):
            self._apply(now, actions, effect)

    def _enter_failsafe(self, now: float, reason: str) -> None:
        self._set_phase(now, Phase.FAILSAFE, self.failsafe.enter(reason, self.commands))

    def _run_failsafe(self, now: float, actions: list[Action]) -> None:
        i = self.inputs
        self._apply(now, actions, self.failsafe.step(now, i.status, now - i.status_t, self._seen_armed,
                                                     i.landed_while_armed(), self.pilot.height_m(), self.commands))

    def _apply(self, now: float, actions: list[Action], effect: Effect) -> None:
        """Carry out what the closing or the failsafe decided."""
        match effect:
            case Say(reason):
                self._set_reason(now, reason)
            case Finish(reason):
                self._finish(now, False, reason)
            case Abort(reason):
                self._abort(now, reason)
            case EnterFailsafe(reason):
                self._enter_failsafe(now, reason)
            case EnterDisarm(reason):
                self._set_phase(now, Phase.DISARM, reason)
            case Command(command):
                self._command_step(now, actions, command)

    def _attempt_failed(self, now: float, why: str) -> None:
        delay = self.commands.failed(now)
        if delay is None:
            if self.phase is Phase.FAILSAFE:
                self._finish(now, False, self.failsafe.gave_up(self.cfg.max_retries, why))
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

    def _command_step(self, now: float, actions: list[Action], command: str, mode: str | None = None) -> None:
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
                self._attempt_failed(now, describe_unconfirmed(command, self.inputs.status, self.cfg.confirm_timeout_s))
            return
        if ch.due(now):
            self._send(now, actions, command, mode)

    # --- setpoints outside the pilot's flight -----------------------------------------------

    def _idle_setpoint(self, now: float, actions: list[Action], thrust: float | None = None) -> bool:
        """An idle setpoint (level, ``thrust``, default the idle thrust) when the idle grid has a slot."""
        if not self.idle_grid.due(now):
            return False
        out = self.out
        out.thrust = self.cfg.idle_thrust if thrust is None else thrust
        out.z_sp = out.vz_sp = math.nan
        out.attitude(actions, 0.0, 0.0, out.thrust)
        if self.first_setpoint_t is None and self.phase is Phase.STREAM:
            self.first_setpoint_t = now
        return True

    def _landed_setpoint(self, now: float, actions: list[Action]) -> None:
        """After ground contact: level, the thrust ramped from where the cascade left it down to
        ``landed_thrust`` over ``thrust_cut_s``, then held there (on the idle grid)."""
        cfg = self.cfg
        t0, th0 = self._cut
        frac = min(1.0, max(0.0, (now - t0) / cfg.thrust_cut_s))
        self._idle_setpoint(now, actions, th0 + (cfg.landed_thrust - th0) * frac)

    def _ride_through(self, now: float, actions: list[Action]) -> None:
        """No estimate for a moment in flight: level, at the learnt hover thrust, on the idle grid
        (fresh setpoints: PX4 keeps OFFBOARD), until estimates return or the estimate goes stale."""
        if self.inputs.begin_hole():
            self._set_reason(now, f"no estimate for {(now - self.inputs.est_t) * 1000:.0f} ms: holding level at "
                                  f"hover thrust {self.alt.hover_estimate():.3f} (LAND after "
                                  f"{self.cfg.estimate_timeout_s * 1000:.0f} ms)")
        self.out.roll_sp = self.out.pitch_sp = 0.0
        self._idle_setpoint(now, actions, self.alt.hover_estimate())

    def _publish(self, now: float, actions: list[Action], force: bool = False) -> None:
        key = (self.phase, self.reason, self.retry, self.runner.index, self.done)
        if self.status_pacer.due(now, key, force):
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
        if self.closing.active:
            self._run_closing(now, actions)
            return
        link = self.inputs.link_problem(now)
        est = self.inputs.estimate_problem(now)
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
        s = self.inputs.status
        if not ((flying or self.phase is Phase.DISARM) and s is not None and not link):
            return False
        if self._seen_armed and not s.armed:
            # PX4 reports "on the ground" whenever it is disarmed: only what it said while still
            # armed (or our own height) tells a landing from a disarm in the air
            height = self.pilot.height_m()
            if self.phase in (Phase.LAND, Phase.DISARM) and (self.phase is Phase.DISARM or height < 1.0
                                                              or self.inputs.landed_while_armed()):
                self.touchdown_t = self.touchdown_t or now
                self._set_phase(now, Phase.DONE, self._done_reason())
                self._finish(now, not self.runner.failure, self._done_reason())
            else:
                z_ground = self.pilot.z_ground
                on_ground = self.inputs.landed_while_armed() or (z_ground is not None and height < 0.3)
                where = "on the ground" if on_ground or z_ground is None else "in flight"
                self._abort(now, f"PX4 disarmed the vehicle {where} (mode {mode_name(s)}); "
                                 "stopped commanding, will not re-arm")
            return True
        # PX4 landing in LAND is what we asked for when the pilot lands by PX4's LAND
        px4_lands = self.phase is Phase.LAND and self.pilot.land_command is not None and is_landing(s)
        if not is_offboard(s) and not px4_lands:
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
        elif refused := self.setpoint_watch.problem(self.inputs.status):
            self._enter_failsafe(now, f"{refused} while armed")
        elif self.phase is Phase.LAND and now - self.phase_t > cfg.land_timeout_s:
            self._enter_failsafe(now, f"landing took longer than {cfg.land_timeout_s:g} s")
        elif (self.phase in FLIGHT and self.pilot.rides_through_holes
              and now - self.inputs.est_t > cfg.ride_through_after_s):
            self._ride_through(now, actions)
        elif (self.phase in FLIGHT and self.pilot.flies_our_estimate and self.inputs.est is not None
              and (lost := self.attitude_check.step(now, self.inputs.est.roll_rad, self.inputs.est.pitch_rad))):
            self._enter_failsafe(now, f"{lost} while armed")  # we no longer know the vehicle's attitude
        elif self.phase in FLIGHT and (outside := self.envelope.step(
                now, None if self.inputs.est is None else self.inputs.est.vehicle, self.alt.last)):
            self._apply(now, actions, outside)  # a vehicle our controller cannot fly: PX4 lands it

    # --- the phase table: one handler per phase (now, actions, link problem, estimate problem) ---

    def _on_wait_link(self, now: float, actions: list[Action], link: str, est: str) -> None:
        s = self.inputs.status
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
        cfg, i = self.cfg, self.inputs
        if link:
            self._set_phase(now, Phase.WAIT_LINK, link)
        elif est:
            self._set_reason(now, f"waiting for the estimate: {est}")
            self._check_start_timeout(now)
        elif wait := self.readiness.not_ready(now, i.status, i.px4_uptime_s(now), i.hb_t):
            if wait[0] != self._wait_kind:
                self._wait_kind = wait[0]
                self._set_reason(now, wait[1])
            self._check_start_timeout(now)
        else:
            self._wait_kind = ""
            self._stream_t = now
            self._stream_count = 0
            if cfg.yaw_rad is None and i.px4_yaw is not None:
                self.out.yaw_sp = i.px4_yaw
            self._set_phase(now, Phase.STREAM, f"streaming idle setpoints for {cfg.stream_s:g} s before "
                                               "asking for OFFBOARD")
            self._step(now, actions)

    def _on_stream(self, now: float, actions: list[Action], link: str, est: str) -> None:
        cfg = self.cfg
        if self._idle_setpoint(now, actions):
            self._stream_count += 1
        assert self._stream_t is not None
        if now - self._stream_t >= cfg.stream_s and self._stream_count >= cfg.min_stream_setpoints:
            # "" once the bridge's status shows our idle stream forwarded and the vehicle held by us
            if unheard := self.setpoint_watch.unconfirmed(now, self.inputs.status, now - self._stream_t, cfg.stream_s):
                self._set_reason(now, unheard)
                self._check_start_timeout(now)
            else:
                self._set_phase(now, Phase.REQUEST_OFFBOARD, "asking PX4 for OFFBOARD")
                self._step(now, actions)

    def _on_request_offboard(self, now: float, actions: list[Action], link: str, est: str) -> None:
        self._idle_setpoint(now, actions)
        if is_offboard(self.inputs.status) and self.commands.pending is None:
            self._set_phase(now, Phase.ARM, "in OFFBOARD; arming")
            self._step(now, actions)
        else:
            self._command_step(now, actions, "set_mode", "OFFBOARD")

    def _on_arm(self, now: float, actions: list[Action], link: str, est: str) -> None:
        cfg = self.cfg
        s = self.inputs.status
        self._idle_setpoint(now, actions)
        if not is_offboard(s) and not self.armed_by_us:
            self._offboard_losses += 1
            if self._offboard_losses > cfg.max_retries:
                self._abort(now, f"PX4 keeps leaving OFFBOARD before arming (now {mode_name(s)})")
            else:
                self._set_phase(now, Phase.REQUEST_OFFBOARD,
                                f"PX4 left OFFBOARD before arming (now {mode_name(s)}); asking again")
        elif s is not None and s.armed and is_offboard(s) and self.armed_by_us and self.commands.pending is None:
            settle = self.inputs.alt_reset_t + cfg.alt_settle_s - now
            if settle > 0:  # idle on the ground meanwhile (PX4 auto-disarms only after COM_DISARM_PRFLT)
                self._set_reason(now, f"armed in OFFBOARD; taking off in {settle:.1f} s, once the altimeter has "
                                      "settled (PX4 recalibrated its barometer)")
            else:
                self._start_mission(now)
        else:
            self._command_step(now, actions, "arm")

    def _on_mission(self, now: float, actions: list[Action], link: str, est: str) -> None:
        zv = self.pilot.z_vz()
        if zv is None or self.runner.index < 0:
            return
        pilot = self.pilot
        nxt = self.runner.next_index(now, pilot.height_m(), zv[1], pilot.north_east_error_m(now),
                                     pilot.horizontal_speed_m_s(now))
        if nxt is not None:
            self._enter_step(now, nxt)

    def _on_land(self, now: float, actions: list[Action], link: str, est: str) -> None:
        step = self.pilot.land_step(now)
        if step.touchdown is not None:
            self._touched_down(now, step.touchdown)
        elif step.watching:
            self._set_reason(now, step.watching)
            if self.touchdown_t is None and step.on_ground:
                self.touchdown_t = now
        elif step.command:
            self._command_step(now, actions, step.command)

    def _on_disarm(self, now: float, actions: list[Action], link: str, est: str) -> None:
        cfg = self.cfg
        s, e = self.inputs.status, self.inputs.est
        if (not self._stream_stopped and e is not None and not est and self.touchdown_t is not None
                and e.vz_ned_m_s > cfg.fall_vz_m_s and not (s is not None and not s.armed)):
            # falling: the contact was not the ground; fly the descent again
            self.touchdown_t = None
            self.alt.reset(e.vz_ned_m_s)
            self.touchdown.reset()
            self._set_phase(now, Phase.LAND, f"descending at {e.vz_ned_m_s:.2f} m/s after the thrust cut: "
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
            self._command_step(now, actions, "disarm")

    def _on_failsafe(self, now: float, actions: list[Action], link: str, est: str) -> None:
        self._run_failsafe(now, actions)

    _PHASES = {
        Phase.WAIT_LINK: _on_wait_link, Phase.WAIT_ESTIMATE: _on_wait_estimate, Phase.STREAM: _on_stream,
        Phase.REQUEST_OFFBOARD: _on_request_offboard, Phase.ARM: _on_arm, Phase.MISSION: _on_mission,
        Phase.LAND: _on_land, Phase.DISARM: _on_disarm, Phase.FAILSAFE: _on_failsafe,
    }  # DONE and ABORTED: nothing to do

    def _check_start_timeout(self, now: float) -> None:
        if self.cfg.start_timeout_s > 0 and self.t_start is not None and now - self.t_start > self.cfg.start_timeout_s:
            self._abort(now, f"not ready after {self.cfg.start_timeout_s:g} s: {self.reason}")

    def _done_reason(self) -> str:
        if self.runner.failure:
            return f"landed and disarmed, but the mission failed: {self.runner.failure}"
        return f"mission '{self.mission.name}' complete: landed and disarmed"

    # --- the mission ------------------------------------------------------------------------

    def _start_mission(self, now: float) -> None:
        if cannot := self.pilot.start():
            self._abort(now, cannot)
            return
        self.takeoff_t = now
        self._set_phase(now, Phase.MISSION, "armed in OFFBOARD; flying the mission")
        self._enter_step(now, 0)

    def _enter_step(self, now: float, index: int) -> None:
        step = self.runner.enter(now, index, self.pilot.height_m())
        # the status published with the step change carries the step's setpoint, not the last one
        target = self.runner.target_m()
        z_ground = self.pilot.z_ground
        self.out.z_sp = math.nan if step.kind == "land" or target is None or z_ground is None else z_ground - target
        if step.kind == "land":
            self._set_phase(now, Phase.LAND, self.pilot.landing_reason)
            self.touchdown.reset()
            return
        self._set_reason(now, f"step {index + 1}/{len(self.mission.steps)}: {step.name}")

    def _touched_down(self, now: float, td: Touchdown) -> None:
        """Ground contact in our own landing: DISARM, the thrust down so that PX4's land detector concludes."""
        cfg = self.cfg
        self.touchdown_t = now
        self.touchdown_vz = td.vz_ned_m_s
        thrust = self.out.thrust
        self._cut = (now, thrust if math.isfinite(thrust) else cfg.landed_thrust)
        self._set_phase(now, Phase.DISARM, f"touchdown ({td.how}); thrust down to {cfg.landed_thrust:g} for PX4's "
                                           "land detector, then disarming")
