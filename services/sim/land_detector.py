"""PX4's multicopter land detector, as the sim's autopilot runs it (pure, no I/O).

After PX4's src/modules/land_detector/MulticopterLandDetector.cpp and LandDetector.cpp: three
stages, each held for LNDMC_TRIG_TIME / 3 by a hysteresis that delays only the way to true
(systemlib::Hysteresis):

1. ground contact: low thrust (below the minimum plus 30 % of the way to hover, 60 % once the
   hover-thrust estimate is valid), no vertical movement (|vz| <= LNDMC_Z_VEL_MAX, 2.5x once maybe
   landed), no horizontal movement (LNDMC_XY_VEL_MAX); in climb-rate control while in air also a
   commanded descent (vz setpoint above DESCENT_TRAJECTORY_VZ_THRESHOLD);
2. maybe landed: ground contact, minimal thrust (the minimum plus 10 % of the way to hover in
   climb-rate control, else MPC_MANTHR_MIN + 0.01), no rotation (LNDMC_ROT_MAX, 2.5x once maybe
   landed);
3. landed: maybe landed, held once more.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# MulticopterLandDetector.cpp: a descent trajectory setpoint counts from this vertical speed (m/s, down)
DESCENT_TRAJECTORY_VZ_THRESHOLD = 0.6


def hysteresis(condition: bool, state: bool, since_us: int | None, t_us: int,
               hold_us: float) -> tuple[bool, int | None]:
    """PX4's systemlib::Hysteresis delaying only the way to true: (state, since). A true state
    stays true while the condition holds; false at once when it does not."""
    if not condition:
        return False, None
    if state:
        return True, since_us
    if since_us is None:
        since_us = t_us
    return t_us - since_us >= hold_us, since_us


@dataclass(frozen=True)
class LandDetectorInput:
    """One update: PX4's own estimate and setpoints (not the truth)."""

    t_us: int
    thrust_sp: float  # collective thrust setpoint, 0..1
    hover_thrust: float
    hover_estimate_valid: bool  # MPC_USE_HTE and the hover-thrust estimate valid for 1 s
    vz_ned_m_s: float
    vxy_m_s: float
    vz_sp_ned_m_s: float  # NaN when there is none
    climb_rate_control: bool  # vehicle_control_mode.flag_control_climb_rate_enabled
    rotation_rad_s: float  # |(p, q)| of the filtered body rates


class MulticopterLandDetector:
    def __init__(self, params: dict[str, float], landed: bool = True) -> None:
        self.params = params
        self.ground_contact = self.maybe_landed = self.landed = landed
        self._contact_since_us: int | None = None
        self._maybe_since_us: int | None = None
        self._landed_since_us: int | None = None

    def restart(self, t_us: int, landed: bool) -> None:
        """Arming: the stages start over from the vehicle's state (on the ground: all true)."""
        self.ground_contact = self.maybe_landed = self.landed = landed
        self._contact_since_us = self._maybe_since_us = self._landed_since_us = t_us

    def force_landed(self) -> None:
        """Disarmed: PX4 is on the ground as far as the detector goes."""
        self.ground_contact = self.maybe_landed = self.landed = True

    def update(self, u: LandDetectorInput) -> bool:
        """The landed verdict after this update."""
        prm = self.params
        stage_us = prm["LNDMC_TRIG_TIME"] * 1e6 / 3.0
        thrust = min(max(u.thrust_sp, 0.0), 1.0)
        thr_min, hover = prm["MPC_THR_MIN"], u.hover_thrust
        low_throttle = thrust <= thr_min + (hover - thr_min) * (0.6 if u.hover_estimate_valid else 0.3)
        vz_max = prm["LNDMC_Z_VEL_MAX"] * (2.5 if self.maybe_landed else 1.0)
        contact = (low_throttle and abs(u.vz_ned_m_s) <= vz_max and u.vxy_m_s <= prm["LNDMC_XY_VEL_MAX"])
        if u.climb_rate_control and not self.maybe_landed and not self.landed:
            # ground contact requires a commanded descent until landed
            vz_sp = u.vz_sp_ned_m_s
            contact = contact and vz_sp == vz_sp and vz_sp > DESCENT_TRAJECTORY_VZ_THRESHOLD
        sys_min = thr_min + (hover - thr_min) * 0.1 if u.climb_rate_control else prm["MPC_MANTHR_MIN"] + 0.01
        rot_max = math.radians(prm["LNDMC_ROT_MAX"]) * (2.5 if self.maybe_landed else 1.0)
        self.ground_contact, self._contact_since_us = hysteresis(contact, self.ground_contact, self._contact_since_us,
                                                                 u.t_us, stage_us)
        maybe = thrust <= sys_min and u.rotation_rad_s <= rot_max and self.ground_contact
        self.maybe_landed, self._maybe_since_us = hysteresis(maybe, self.maybe_landed, self._maybe_since_us, u.t_us,
                                                             stage_us)
        self.landed, self._landed_since_us = hysteresis(self.maybe_landed, self.landed, self._landed_since_us,
                                                        u.t_us, stage_us)
        return self.landed
