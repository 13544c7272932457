"""Who flies the mission (pure: no I/O, ``now`` is an argument): one interface, two pilots.

- :class:`AttitudePilot` (``setpoint_kind = "attitude"``, the default): our cascade flies on our
  estimate: on every estimate the altitude law (``altitude.py``) and, with ``position_hold``, the
  x/y hold (``horizontal.py``) on our estimate's horizontal channel give an attitude setpoint (at
  most ``max_setpoint_hz``: ``pacing.ImuGrid``). When our horizontal channel is not valid (no GPS
  fused yet, a coast beyond its bound) the hold falls back to PX4's local position (EKF2), said
  in the status (``horizontal_source``); with neither, level. It lands itself, ground contact
  from what the vehicle does (``touchdown.py``), and an estimate hole is ridden through.
- :class:`PositionPilot` (``"position"``): PX4's own position controller flies the same mission
  from position setpoints on PX4's local position (its EKF2), x/y held where it armed, and PX4's
  LAND mode lands it; the vehicle's height is PX4's. The baseline the cascade is measured against.

The sequencer's phase table calls the pilot it was given (:func:`make_pilot`) and never asks which.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

from schemas.enums import LandedState
from schemas.messages import EstimatorState
from services.controller.actions import Action
from services.controller.altitude import AltitudeController
from services.controller.estimate_watch import Px4TiltOffset
from services.controller.horizontal import HorizontalHold
from services.controller.inputs import Inputs
from services.controller.mission import Mission
from services.controller.mission_runner import MissionRunner
from services.controller.outputs import Outputs
from services.controller.pacing import ImuGrid
from services.controller.phases import FLIGHT, Phase
from services.controller.sequencer_config import SequencerConfig
from services.controller.touchdown import Touchdown, TouchdownDetector
from services.controller.vehicle_view import is_landing, mode_name

ESTIMATE = "estimate"  # our estimator's horizontal channel
LOCAL_POSITION = "px4_local_position"  # PX4's EKF2: the declared fallback


def horizontal_valid(est: EstimatorState | None) -> bool:
    """Our estimate's horizontal channel can be flown: said valid, and every number finite."""
    return (est is not None and est.horizontal.valid
            and all(math.isfinite(v) for v in (est.x_ned_m, est.y_ned_m, est.vx_ned_m_s, est.vy_ned_m_s)))


@dataclass(frozen=True)
class HorizontalFix:
    """What the horizontal hold flies on: one source's position and velocity (NED, its frame), the
    heading that frame's tilt is computed in, and the external acceleration to feed forward."""

    source: str
    x_ned_m: float
    y_ned_m: float
    vx_ned_m_s: float
    vy_ned_m_s: float
    yaw_rad: float
    ext_accel_ned_m_s2: tuple[float, float] = (0.0, 0.0)


@dataclass(frozen=True)
class LandStep:
    """What the LAND phase does now (nothing, when all is empty)."""

    touchdown: Touchdown | None = None  # our landing: ground contact (then DISARM: the thrust cut)
    watching: str = ""  # PX4 lands: what it is doing (the phase's reason)
    on_ground: bool = False  # ... and its status says on the ground
    command: str = ""  # the command to send (and follow up) now


class Pilot(ABC):
    """What both pilots share: the take-off point (``z_ground``), the height above it by whoever's
    estimate flies, and the mission's start."""

    needs_local_z = False  # a local position without a valid z / vz is no local position
    rides_through_holes = False  # a hole in our estimates in flight is ridden through (level, hover thrust)
    flies_our_estimate = False  # the vehicle flies on our estimate (checked against PX4's attitude)
    tilt_offset: Px4TiltOffset | None = None  # EKF2's tilt error, added to our held setpoints
    land_command: str | None = None  # the command the LAND phase sends and waits for
    landing_reason = ""  # the LAND phase's reason as it begins
    cannot_start = ""  # why the mission cannot start when there is no height (z_vz() is None)

    def __init__(self, cfg: SequencerConfig, mission: Mission, alt: AltitudeController, hold: HorizontalHold,
                 runner: MissionRunner, inputs: Inputs, out: Outputs) -> None:
        self.cfg = cfg
        self.mission = mission
        self.alt = alt
        self.hold = hold
        self.runner = runner
        self.inputs = inputs
        self.out = out
        self.z_ground: float | None = None  # the take-off point (NED z, m, by the flying estimate)
        # the take-off point's x, y in each horizontal source's own frame (ours, EKF2's): the
        # mission's north / east are added to the frame that flies
        self.origins: dict[str, tuple[float, float]] = {}
        self.horizontal_source = ""  # the source the hold flew last ("" none)

    @abstractmethod
    def z_vz(self) -> tuple[float, float] | None:
        """Height and vertical speed (NED) by the estimate that flies; None when there is none."""

    def height_m(self) -> float:
        zv = self.z_vz()
        if zv is None or self.z_ground is None:
            return 0.0
        return self.z_ground - zv[0]

    def start(self) -> str:
        """Take off from here: "" when started, else why the mission cannot start."""
        est, lp = self.inputs.est, self.inputs.lp
        assert est is not None
        zv = self.z_vz()
        if zv is None:
            return self.cannot_start
        self.z_ground = zv[0]
        self.alt.reset(est.vz_ned_m_s)
        self.origins = {}
        if horizontal_valid(est):
            self.origins[ESTIMATE] = (est.x_ned_m, est.y_ned_m)
        if lp is not None:
            self.origins[LOCAL_POSITION] = (lp.x_ned_m, lp.y_ned_m)
        self.hold.reset()
        return ""

    def horizontal_setpoint(self, source: str, x_ned_m: float, y_ned_m: float) -> tuple[float, float]:
        """The mission's horizontal point in ``source``'s frame. A source first seen in flight
        (GPS fused only after the take-off) takes the vehicle's place now as the current point."""
        north, east = self.runner.target_north_east_m()
        if source not in self.origins:
            self.origins[source] = (x_ned_m - north, y_ned_m - east)
        x0, y0 = self.origins[source]
        return x0 + north, y0 + east

    def north_east_error_m(self, now: float) -> tuple[float, float]:
        """Where the vehicle is minus the mission's horizontal point, by the source that flew last."""
        fix = self.horizontal_fix(now)
        if fix is None:
            return (0.0, 0.0)
        x_sp, y_sp = self.horizontal_setpoint(fix.source, fix.x_ned_m, fix.y_ned_m)
        return (fix.x_ned_m - x_sp, fix.y_ned_m - y_sp)

    def horizontal_speed_m_s(self, now: float) -> float:
        fix = self.horizontal_fix(now)
        return 0.0 if fix is None else math.hypot(fix.vx_ned_m_s, fix.vy_ned_m_s)

    def horizontal_fix(self, now: float) -> HorizontalFix | None:
        """The horizontal state the hold flies now, or None (level)."""
        return None

    @abstractmethod
    def on_local_position(self, now: float, dt_s: float, phase: Phase, actions: list[Action]) -> bool:
        """A new local position (taken by the inputs). True when it is an event for the phase table."""

    @abstractmethod
    def fly(self, est: EstimatorState, dt_s: float, now: float, phase: Phase, actions: list[Action]) -> bool:
        """A new, healthy estimate in flight. True when the law ran on it (the phase table steps again)."""

    @abstractmethod
    def land_step(self, now: float) -> LandStep:
        """What the LAND phase does now."""


class AttitudePilot(Pilot):
    """Our cascade flies on our estimate, and lands the vehicle itself."""

    rides_through_holes = True
    flies_our_estimate = True

    def __init__(self, cfg: SequencerConfig, mission: Mission, alt: AltitudeController, hold: HorizontalHold,
                 runner: MissionRunner, inputs: Inputs, out: Outputs, touchdown: TouchdownDetector,
                 grid: ImuGrid) -> None:
        super().__init__(cfg, mission, alt, hold, runner, inputs, out)
        self.touchdown = touchdown
        self.grid = grid
        self.tilt_offset = Px4TiltOffset(cfg.px4_tilt_offset_tau_s, math.radians(cfg.px4_tilt_offset_max_deg))
        self.landing_reason = f"landing: descending at {cfg.land_speed_m_s:g} m/s"

    def z_vz(self) -> tuple[float, float] | None:
        est = self.inputs.est
        return None if est is None else (est.z_ned_m, est.vz_ned_m_s)

    def landed(self) -> bool:
        """PX4's land detector when it says, else our height."""
        s = self.inputs.status
        if s is not None and s.landed_state != LandedState.UNDEFINED:
            return s.landed_state == LandedState.ON_GROUND
        return self.height_m() < 0.1

    def horizontal_fix(self, now: float) -> HorizontalFix | None:
        """Our estimate's horizontal channel when valid; else PX4's local position when fresh (the
        declared fallback: EKF2's frame, the heading we command); else None."""
        est, lp = self.inputs.est, self.inputs.lp
        if horizontal_valid(est):
            assert est is not None
            yaw = est.yaw_rad if math.isfinite(est.yaw_rad) else self.out.yaw_sp
            return HorizontalFix(ESTIMATE, est.x_ned_m, est.y_ned_m, est.vx_ned_m_s, est.vy_ned_m_s, yaw,
                                 (est.ext_accel_x_ned_m_s2, est.ext_accel_y_ned_m_s2))
        if lp is not None and self.inputs.lp_fresh(now, self.cfg.position_timeout_s):
            return HorizontalFix(LOCAL_POSITION, lp.x_ned_m, lp.y_ned_m, lp.vx_ned_m_s, lp.vy_ned_m_s,
                                 self.out.yaw_sp)
        return None

    def _hold(self, fix: HorizontalFix, dt_s: float) -> None:
        """One step of the x/y hold on ``fix`` (a change of source keeps the integrators: both
        frames are NED, and the wind they hold is the same)."""
        out, hold = self.out, self.hold
        hold.x_sp, hold.y_sp = self.horizontal_setpoint(fix.source, fix.x_ned_m, fix.y_ned_m)
        self.horizontal_source = fix.source
        roll, pitch = hold.update(fix.x_ned_m, fix.y_ned_m, fix.vx_ned_m_s, fix.vy_ned_m_s, fix.yaw_rad, dt_s,
                                  ext_accel_ned_m_s2=fix.ext_accel_ned_m_s2)
        off = self.tilt_offset  # our pilot: PX4 flies the tilt we meant
        if off is not None:
            roll, pitch = roll + off.roll_rad, pitch + off.pitch_rad
        out.roll_sp, out.pitch_sp = roll, pitch

    def _holding(self, phase: Phase) -> bool:
        return self.mission.position_hold and phase in FLIGHT and not self.landed()

    def on_local_position(self, now: float, dt_s: float, phase: Phase, actions: list[Action]) -> bool:
        """The fallback x/y hold runs on PX4's local position when our horizontal channel is not
        valid; the setpoint goes out with the next estimate."""
        fix = self.horizontal_fix(now)
        if fix is not None and fix.source == LOCAL_POSITION and self._holding(phase):
            self._hold(fix, dt_s)
        elif fix is None or not self._holding(phase):
            self.out.roll_sp = self.out.pitch_sp = 0.0
            self.horizontal_source = ""
        return False

    def fly(self, est: EstimatorState, dt_s: float, now: float, phase: Phase, actions: list[Action]) -> bool:
        """The cascade on this estimate: the step's altitude, or the descent (LAND: 0.7 m/s, slower
        below ``slow_height_m``); the setpoint when the IMU grid has a slot for it."""
        assert self.z_ground is not None
        cfg, out = self.cfg, self.out
        landed = self.landed()
        if self.tilt_offset is not None:
            self.tilt_offset.ours(est.t_us, est.roll_rad, est.pitch_rad)
        hint = est.vehicle.hover_thrust if est.vehicle.converged else None  # the identified vehicle
        if phase is Phase.LAND:
            speed = cfg.land_speed_m_s if self.height_m() > cfg.slow_height_m else cfg.touchdown_speed_m_s
            out.z_sp = math.nan
            law = self.alt.update(None, est.z_ned_m, est.vz_ned_m_s, est.roll_rad, est.pitch_rad, dt_s,
                                  landed=landed, vz_sp_override_ned_m_s=speed, hover_thrust_hint=hint)
        else:
            target = self.runner.target_m()
            assert target is not None
            out.z_sp = self.z_ground - target
            law = self.alt.update(out.z_sp, est.z_ned_m, est.vz_ned_m_s, est.roll_rad, est.pitch_rad, dt_s,
                                  landed=landed, hover_thrust_hint=hint)
        out.vz_sp = law.vz_sp_ned_m_s
        out.thrust = law.thrust
        fix = self.horizontal_fix(now) if self._holding(phase) else None
        if fix is None:
            out.roll_sp = out.pitch_sp = 0.0
            self.horizontal_source = ""
        elif fix.source == ESTIMATE:
            self._hold(fix, dt_s)
        if self.grid.take(est.t_us):
            out.attitude(actions, out.roll_sp, out.pitch_sp, law.thrust, est)
        return True

    def land_step(self, now: float) -> LandStep:
        """Ground contact, from what the vehicle does (touchdown.py)."""
        est, s = self.inputs.est, self.inputs.status
        if est is None:
            return LandStep()
        td = self.touchdown.update(now, est.vz_ned_m_s, self.height_m(), self.out.thrust, self.alt.hover,
                                   px4_on_ground=s is not None and s.landed_state == LandedState.ON_GROUND)
        return LandStep(touchdown=td)


class PositionPilot(Pilot):
    """PX4's position controller flies on PX4's local position; PX4's LAND lands the vehicle."""

    needs_local_z = True
    land_command = "land"
    landing_reason = "landing: PX4's LAND mode lands the vehicle"
    cannot_start = "PX4's local position is not valid: PX4's position controller cannot fly the mission"

    def z_vz(self) -> tuple[float, float] | None:
        """PX4's own: its position controller holds its estimate, not ours."""
        lp = self.inputs.lp
        return None if lp is None else (lp.z_ned_m, lp.vz_ned_m_s)

    def on_local_position(self, now: float, dt_s: float, phase: Phase, actions: list[Action]) -> bool:
        """In the mission, with the estimate and the link fine: the step's altitude on PX4's local
        position, x/y held where it armed."""
        inputs = self.inputs
        if phase is Phase.MISSION and not inputs.estimate_problem(now) and not inputs.link_problem(now):
            self._fly_position(actions)
        return True

    def _fly_position(self, actions: list[Action]) -> None:
        lp, out, hold = self.inputs.lp, self.out, self.hold
        assert self.z_ground is not None and lp is not None
        target = self.runner.target_m()
        if target is None:
            return
        out.z_sp = self.z_ground - target
        out.vz_sp = out.thrust = math.nan
        hold.x_sp, hold.y_sp = self.horizontal_setpoint(LOCAL_POSITION, lp.x_ned_m, lp.y_ned_m)
        self.horizontal_source = LOCAL_POSITION
        out.position(actions, hold.x_sp, hold.y_sp, out.z_sp)

    def horizontal_fix(self, now: float) -> HorizontalFix | None:
        lp = self.inputs.lp
        if lp is None:
            return None
        return HorizontalFix(LOCAL_POSITION, lp.x_ned_m, lp.y_ned_m, lp.vx_ned_m_s, lp.vy_ned_m_s, self.out.yaw_sp)

    def fly(self, est: EstimatorState, dt_s: float, now: float, phase: Phase, actions: list[Action]) -> bool:
        return False  # PX4 flies on its own estimate

    def land_step(self, now: float) -> LandStep:
        """PX4's LAND: commanded until the status shows PX4 landing; it disarms by itself on the
        ground (the disarm, seen in the status, ends the flight)."""
        s = self.inputs.status
        if s is not None and is_landing(s):
            return LandStep(watching=f"PX4 is landing (mode {mode_name(s)}); waiting for it to disarm",
                            on_ground=s.landed_state == LandedState.ON_GROUND)
        return LandStep(command="land")


def make_pilot(cfg: SequencerConfig, mission: Mission, alt: AltitudeController, hold: HorizontalHold,
               runner: MissionRunner, inputs: Inputs, out: Outputs, touchdown: TouchdownDetector,
               grid: ImuGrid) -> Pilot:
    """The pilot ``cfg.setpoint_kind`` names."""
    if cfg.setpoint_kind == "position":
        return PositionPilot(cfg, mission, alt, hold, runner, inputs, out)
    return AttitudePilot(cfg, mission, alt, hold, runner, inputs, out, touchdown, grid)
