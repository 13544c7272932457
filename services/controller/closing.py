"""How the controller lets go of the vehicle (pure: no I/O, ``now`` is an argument).

- :class:`Failsafe` (the FAILSAFE phase): no more setpoints; PX4 commanded to LAND, retried, but
  only while the status still shows OFFBOARD. Done once the status shows PX4 landing (watched,
  commanding nothing, until it disarms, at most ``failsafe_watch_s``, so that the outcome is
  known), any other mode (PX4 or the pilot has control: never overridden), or the vehicle disarmed.
- :class:`Closing`: stopping or aborting before the mission with an arm command in flight (or
  accepted): wait for its answer (``arm_answer_wait_s``); if PX4 armed, disarm again before
  letting go (or, should PX4 say the vehicle is in the air, FAILSAFE).
- :class:`EnvelopeWatch`: a vehicle our controller cannot fly (outside the envelope): the
  identified thrust-to-weight ratio below ``envelope_min_thrust_to_weight``, or the collective at
  its maximum for ``envelope_saturation_s`` while climbing or holding (too heavy, too weak: it
  cannot climb, or barely hold): FAILSAFE, said in one line, PX4 lands it.

Both decide; the sequencer's phase table carries out what they return (:data:`Effect`): stay
saying why (:class:`Say`), finish or abort, enter FAILSAFE or DISARM, or the phase's command step
(:class:`Command`). They touch only the command channel given to them (dropping what is in flight).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from schemas.enums import LandedState
from schemas.messages import VehicleCommandResult, VehicleIdentity, VehicleStatus
from services.controller.altitude import AltitudeOutput
from services.controller.command_channel import CommandChannel
from services.controller.vehicle_view import is_landing, is_offboard, mode_name


@dataclass(frozen=True)
class Say:
    reason: str  # stay in the phase; this is why


@dataclass(frozen=True)
class Finish:
    reason: str  # done, not a success


@dataclass(frozen=True)
class Abort:
    reason: str


@dataclass(frozen=True)
class EnterFailsafe:
    reason: str


@dataclass(frozen=True)
class EnterDisarm:
    reason: str


@dataclass(frozen=True)
class Command:
    command: str  # send it when due; an accepted one must show in the status


Effect = Say | Finish | Abort | EnterFailsafe | EnterDisarm | Command


class Failsafe:
    def __init__(self, status_timeout_s: float, confirm_timeout_s: float, watch_s: float) -> None:
        self.status_timeout_s = status_timeout_s
        self.confirm_timeout_s = confirm_timeout_s
        self.watch_s = watch_s
        self.reason = ""  # why the failsafe
        self.land_accepted = False  # PX4 accepted a LAND of ours (in any phase)
        self.px4_landing_since: float | None = None  # PX4 seen landing by itself since
        self.px4_landing_how = ""

    def enter(self, reason: str, commands: CommandChannel) -> str:
        """The failsafe begins: whatever was in flight no longer matters (LAND goes out now). The
        phase's reason."""
        self.reason = reason
        commands.drop()
        return f"{reason}: stopped offboard control, commanding PX4 to LAND"

    def accepted(self, command: str) -> None:
        self.land_accepted = self.land_accepted or command == "land"

    def gave_up(self, retries: int, why: str) -> str:
        return f"{self.reason}; gave up commanding LAND after {retries} retries: {why}"

    def step(self, now: float, status: VehicleStatus | None, status_age_s: float, seen_armed: bool,
             landed_while_armed: bool, height_m: float, commands: CommandChannel) -> Effect:
        """``seen_armed``: the status has shown the vehicle armed by us; ``landed_while_armed``:
        PX4 said on the ground while still armed (``Inputs.landed_while_armed``)."""
        s, fs = status, self.reason
        if s is not None and s.link_up and status_age_s <= self.status_timeout_s:
            if seen_armed and not s.armed:
                if self.px4_landing_since is not None and (landed_while_armed or height_m < 1.0):
                    return Finish(f"{fs}; {self.px4_landing_how}; landed and disarmed")
                return Finish(f"{fs}; PX4 disarmed the vehicle (mode {mode_name(s)})")
            if is_landing(s):
                # our LAND accepted, or in flight and the status already shows it taken (the
                # heartbeat can come before the bridge's answer). Nothing more to command: watch
                # PX4 land (up to watch_s) so that the outcome is known and reported
                if self.px4_landing_since is None:
                    pending = commands.pending
                    ours = self.land_accepted or (pending is not None and pending.command == "land")
                    how = "PX4 accepted LAND and lands by itself" if ours else "PX4 is landing by itself"
                    self.px4_landing_since = now
                    self.px4_landing_how = f"{how} (mode {mode_name(s)})"
                    commands.drop()
                if self.watch_s <= 0 or now - self.px4_landing_since > self.watch_s:
                    tail = "" if self.watch_s <= 0 else f"; still armed after {self.watch_s:g} s"
                    return Finish(f"{fs}; {self.px4_landing_how}{tail}")
                return Say(f"{fs}; {self.px4_landing_how}; watching until it disarms")
            if not is_offboard(s):
                return Finish(f"{fs}; PX4/pilot has control (mode {mode_name(s)}): stopped commanding")
        elif commands.unconfirmed_for_too_long(now, self.confirm_timeout_s):
            # no status to confirm it with: do not send LAND again blindly (the pilot may have taken over)
            return Finish(f"{fs}; PX4 accepted LAND, not confirmed: no vehicle status for {status_age_s:.1f} s")
        return Command("land")


class Closing:
    def __init__(self, arm_answer_wait_s: float) -> None:
        self.arm_answer_wait_s = arm_answer_wait_s
        self.reason = ""  # why we are letting go ("": not closing)
        self.note = ""  # what became of the arm command

    @property
    def active(self) -> bool:
        return bool(self.reason)

    def begin(self, reason: str, armed_by_us: bool, commands: CommandChannel) -> None:
        self.reason = reason
        self.note = "PX4 accepted the arm command" if armed_by_us else ""
        commands.drop()
        commands.new_round()

    def arm_answered(self, ok: bool, result: VehicleCommandResult | None) -> None:
        """The answer to an arm command came (while closing, it says what became of it)."""
        if not self.reason or self.note:
            return
        if ok:
            self.note = "PX4 accepted the arm command that was in flight"
        else:
            self.note = ("the arm command in flight got no answer" if result is None or result.result < 0
                         else "PX4 refused the arm command in flight")

    def final_reason(self, reason: str, armed_by_us: bool) -> str:
        """The abort's reason, closing: why we let go, what became of the arm command, and ``reason``."""
        parts = [self.reason]
        note = self.note or ("the vehicle was not armed" if not armed_by_us else "")
        if note:
            parts.append(note)
        if reason != self.reason:
            parts.append(reason)
        return "; ".join(parts)

    def step(self, now: float, status: VehicleStatus | None, armed_by_us: bool, seen_armed: bool,
             commands: CommandChannel, in_disarm: bool) -> list[Effect]:
        """Make sure the vehicle is left disarmed; ``in_disarm``: the phase is DISARM already."""
        s, wait = status, self.arm_answer_wait_s
        if not armed_by_us and commands.arm_in_flight(now, wait):
            return [Say(f"{self.reason}: waiting up to {wait:g} s for the answer to the arm command in flight "
                        "(disarming if PX4 armed)")]
        if not (armed_by_us or (s is not None and s.armed)):
            if not self.note and commands.arm_unanswered():
                self.note = (f"no answer to the arm command in flight within {wait:g} s; the status shows the "
                             "vehicle disarmed")
            return [Abort(self.reason)]
        armed = self.note or "the vehicle is armed"
        if s is not None and s.landed_state not in (LandedState.UNDEFINED, LandedState.ON_GROUND):
            # off the ground (PX4 says): not ours to disarm; PX4 lands
            reason, self.reason = self.reason, ""
            return [EnterFailsafe(f"{reason}; {armed}, in the air")]
        effects: list[Effect] = [] if in_disarm else [EnterDisarm(f"{self.reason}; {armed}: disarming it again")]
        accepted = in_disarm and commands.accepted_t is not None  # entering DISARM: a new round, nothing accepted
        if s is not None and not s.armed and (accepted or seen_armed):
            self.note = (self.note or "the vehicle was armed") + ": disarmed it again"
            return [*effects, Abort(self.reason)]
        return [*effects, Command("disarm")]


class EnvelopeWatch:
    """Is the vehicle one our controller can fly? Two signs that it is not, each said in one line:

    - the estimator's identification (``EstimatorState.vehicle``, once ``converged``) says a
      thrust-to-weight ratio below ``min_thrust_to_weight``: at full collective the vehicle can
      barely climb, and our collective stops at ``thrust_max`` below that;
    - the collective at its maximum (``AltitudeOutput.saturated`` +1) for ``saturation_s`` on end
      while the law climbs or holds (its vertical speed setpoint not a descent): it cannot climb,
      whatever it weighs (before any identification: a vehicle that never leaves the ground).

    Either is an :class:`EnterFailsafe`: PX4 lands the vehicle (never a fly-away: the weak vehicle
    goes down, and the watch is over at once). ``step`` is called with every law output in flight."""

    def __init__(self, min_thrust_to_weight: float, saturation_s: float, descent_m_s: float = 0.1) -> None:
        self.min_thrust_to_weight = min_thrust_to_weight
        self.saturation_s = saturation_s
        self.descent_m_s = descent_m_s  # a vertical speed setpoint beyond this (down) is a descent
        self._saturated_since: float | None = None
        self.reason = ""  # why the vehicle is outside the envelope ("" while it is not)

    def reset(self) -> None:
        self._saturated_since = None

    def step(self, now: float, vehicle: VehicleIdentity | None, law: AltitudeOutput | None) -> EnterFailsafe | None:
        """The failsafe to enter now (once), or None."""
        if self.reason:
            return None
        if law is not None and law.saturated > 0 and law.vz_sp_ned_m_s <= self.descent_m_s:
            if self._saturated_since is None:
                self._saturated_since = now
            if now - self._saturated_since >= self.saturation_s:
                self.reason = (f"vehicle outside the flight envelope: collective at its maximum "
                               f"{law.thrust:.2f} for {now - self._saturated_since:.1f} s while "
                               f"{'climbing' if law.vz_sp_ned_m_s < -self.descent_m_s else 'holding'} "
                               f"(too heavy or too weak for it)")
        else:
            self._saturated_since = None
        tw = vehicle.thrust_to_weight if vehicle is not None and vehicle.converged else math.nan
        if not self.reason and math.isfinite(tw) and tw < self.min_thrust_to_weight:
            self.reason = (f"vehicle outside the flight envelope: thrust-to-weight {tw:.2f} identified "
                           f"(hover thrust {vehicle.hover_thrust:.2f}), below {self.min_thrust_to_weight:g}")
        return EnterFailsafe(self.reason) if self.reason else None
