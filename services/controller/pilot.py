"""Who flies the mission (pure: no I/O, ``now`` is an argument): one interface, two pilots.

- :class:`AttitudePilot` (``setpoint_kind = "attitude"``, the default): our cascade flies on our
  estimate: on every estimate the altitude law (``altitude.py``) and, with ``position_hold``, the
  x/y hold on PX4's local position give an attitude setpoint (at most ``max_setpoint_hz``:
  ``pacing.ImuGrid``); it lands itself, ground contact from what the vehicle does
  (``touchdown.py``), and an estimate hole is ridden through.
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
        self.hold.reset(lp.x_ned_m if lp else None, lp.y_ned_m if lp else None)
        return ""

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

    def __init__(self, cfg: SequencerConfig, mission: Mission, alt: AltitudeController, hold: HorizontalHold,
                 runner: MissionRunner, inputs: Inputs, out: Outputs, touchdown: TouchdownDetector,
                 grid: ImuGrid) -> None:
        super().__init__(cfg, mission, alt, hold, runner, inputs, out)
        self.touchdown = touchdown
        self.grid = grid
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

    def on_local_position(self, now: float, dt_s: float, phase: Phase, actions: list[Action]) -> bool:
        """The x/y hold (``position_hold``) runs on the local position; the setpoint goes out with
        the next estimate."""
        lp, out = self.inputs.lp, self.out
        assert lp is not None
        if self.mission.position_hold and phase in FLIGHT and not self.landed():
            out.roll_sp, out.pitch_sp = self.hold.update(lp.x_ned_m, lp.y_ned_m, lp.vx_ned_m_s, lp.vy_ned_m_s,
                                                         out.yaw_sp, dt_s)
        else:
            out.roll_sp = out.pitch_sp = 0.0
        return False

    def fly(self, est: EstimatorState, dt_s: float, now: float, phase: Phase, actions: list[Action]) -> bool:
        """The cascade on this estimate: the step's altitude, or the descent (LAND: 0.7 m/s, slower
        below ``slow_height_m``); the setpoint when the IMU grid has a slot for it."""
        assert self.z_ground is not None
        cfg, out = self.cfg, self.out
        landed = self.landed()
        if phase is Phase.LAND:
            speed = cfg.land_speed_m_s if self.height_m() > cfg.slow_height_m else cfg.touchdown_speed_m_s
            out.z_sp = math.nan
            law = self.alt.update(None, est.z_ned_m, est.vz_ned_m_s, est.roll_rad, est.pitch_rad, dt_s,
                                  landed=landed, vz_sp_override_ned_m_s=speed)
        else:
            target = self.runner.target_m()
            assert target is not None
            out.z_sp = self.z_ground - target
            law = self.alt.update(out.z_sp, est.z_ned_m, est.vz_ned_m_s, est.roll_rad, est.pitch_rad, dt_s,
                                  landed=landed)
        out.vz_sp = law.vz_sp_ned_m_s
        out.thrust = law.thrust
        if not (self.mission.position_hold and self.inputs.lp_fresh(now, cfg.position_timeout_s) and not landed):
            out.roll_sp = out.pitch_sp = 0.0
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
        if hold.x_sp is None or hold.y_sp is None:
            hold.x_sp, hold.y_sp = lp.x_ned_m, lp.y_ned_m
        out.position(actions, hold.x_sp, hold.y_sp, out.z_sp)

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
