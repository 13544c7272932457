"""The horizontal position loop (pure: no I/O, no clock; ``dt`` comes in as an argument).

Position hold: P on position to a velocity setpoint (limited), PI on velocity to a horizontal
acceleration, plus a feed-forward of the horizontal force the thrust does not make (wind and
drag, as the estimator estimates it: the tilt cancels it at once instead of waiting for the
integrator), mapped to roll and pitch in the heading frame, tilt limited (on the combined tilt;
while that clamp is active the velocity integrators do not grow, so a long clamp does not wind
them up).

The loop is in accelerations (m/s^2), and a tilt gives ``g tan(tilt)`` on any vehicle whose
thrust holds its height: its gains fit every multirotor; only the drag (which the feed-forward
takes away) differs.

NED, x north, y east; roll and pitch relative to the heading frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from services.controller.altitude import G
from services.controller.pid import PID


@dataclass
class HorizontalGains:
    # stiffer than at first (0.9, 1.8, 0.3): the batch sim's hold about the point went from
    # 10-17 cm to 6-8 cm on SIH's default and on the heavy, weak, high-drag corner (speed RMS the
    # same, 7-10 cm/s: the estimate's noise); in the batch sim, see the issue 25 note
    pos_kp_1_s: float = 1.2  # m/s of velocity setpoint per m of position error
    vel_max_m_s: float = 1.0
    vel_kp_1_s: float = 4.0  # m/s^2 per m/s of velocity error
    vel_ki_1_s2: float = 0.8  # m/s^2 per m of integrated velocity error
    accel_i_limit_m_s2: float = 2.5
    # 34 degrees: a 5 m/s wind on SIH's drag (1 N per m/s on 1 kg) needs 27 (PX4's MPC_TILTMAX_AIR: 45)
    tilt_max_rad: float = 0.6
    ext_ff: float = 1.0  # share of the estimated external acceleration fed forward (0 = off)

    def validate(self) -> None:
        for name in ("pos_kp_1_s", "vel_max_m_s", "vel_kp_1_s", "tilt_max_rad"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"horizontal gain {name} must be > 0, got {v!r}")
        if not (math.isfinite(self.vel_ki_1_s2) and self.vel_ki_1_s2 >= 0):
            raise ValueError(f"horizontal gain vel_ki_1_s2 must be >= 0, got {self.vel_ki_1_s2!r}")
        if not (math.isfinite(self.ext_ff) and 0.0 <= self.ext_ff <= 1.0):
            raise ValueError(f"horizontal gain ext_ff must be within [0, 1], got {self.ext_ff!r}")
        if self.tilt_max_rad > 0.8:
            raise ValueError(f"tilt_max_rad {self.tilt_max_rad} is more than 0.8 rad (45 deg, PX4's MPC_TILTMAX_AIR)")


@dataclass
class HorizontalHold:
    """x, y position hold -> (roll, pitch) in rad, for a vehicle holding heading ``yaw``."""

    gains: HorizontalGains = field(default_factory=HorizontalGains)

    def __post_init__(self) -> None:
        self.gains.validate()
        g = self.gains
        lim = G * math.tan(g.tilt_max_rad)
        self._pid = [PID(g.vel_kp_1_s, g.vel_ki_1_s2, 0.0, -lim, lim, g.accel_i_limit_m_s2) for _ in range(2)]
        self.x_sp: float | None = None
        self.y_sp: float | None = None
        self.tilt_clamped = False  # the last update hit the tilt limit

    @property
    def integrals(self) -> tuple[float, float]:
        """The velocity integrators (x, y NED), m/s^2."""
        return self._pid[0].integral, self._pid[1].integral

    def reset(self, x_sp: float | None = None, y_sp: float | None = None) -> None:
        for p in self._pid:
            p.reset()
        self.x_sp, self.y_sp = x_sp, y_sp
        self.tilt_clamped = False

    def update(self, x: float, y: float, vx: float, vy: float, yaw_rad: float, dt_s: float,
               hold_integrator: bool = False, ext_accel_ned_m_s2: tuple[float, float] = (0.0, 0.0),
               ) -> tuple[float, float]:
        """(roll, pitch) for the position ``x, y`` and velocity (NED); ``ext_accel_ned_m_s2``: the
        horizontal acceleration the vehicle gets without tilting (wind, drag), fed forward."""
        g = self.gains
        if not all(math.isfinite(v) for v in (x, y, vx, vy, yaw_rad)):
            raise ValueError("horizontal hold input not finite")
        ex, ey = ext_accel_ned_m_s2
        if not (math.isfinite(ex) and math.isfinite(ey)):
            ex = ey = 0.0
        if self.x_sp is None or self.y_sp is None:
            self.x_sp, self.y_sp = x, y
        vx_sp = g.pos_kp_1_s * (self.x_sp - x)
        vy_sp = g.pos_kp_1_s * (self.y_sp - y)
        n = math.hypot(vx_sp, vy_sp)
        moving = n > g.vel_max_m_s
        if moving:
            vx_sp, vy_sp = vx_sp * g.vel_max_m_s / n, vy_sp * g.vel_max_m_s / n
        # on the way (the speed limited), the velocity lag of the transit is no steady force: the
        # integrators wait for the arrival (else they overshoot it by what they gathered)
        hold = hold_integrator or moving
        i_before = [p.integral for p in self._pid]
        ax = self._pid[0].update(vx_sp, vx, dt_s, hold_integrator=hold) - g.ext_ff * ex
        ay = self._pid[1].update(vy_sp, vy, dt_s, hold_integrator=hold) - g.ext_ff * ey
        # into the heading frame (forward, right)
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        a_fwd = c * ax + s * ay
        a_right = -s * ax + c * ay
        # a forward acceleration needs nose down (negative pitch); to the right, right wing down
        pitch = -math.atan2(a_fwd, G)
        roll = math.atan2(a_right * math.cos(pitch), G)
        lim = g.tilt_max_rad
        tilt = math.hypot(roll, pitch)
        self.tilt_clamped = tilt > lim
        if self.tilt_clamped:
            roll, pitch = roll * lim / tilt, pitch * lim / tilt
            # anti-windup for the combined clamp (each axis' PID only knows its own, wider limit):
            # an integrator may not grow in the direction of its axis' saturated output
            for pid, i0, a in zip(self._pid, i_before, (ax, ay), strict=True):
                if (pid.integral - i0) * a > 0:
                    pid.integral = i0
        return roll, pitch
