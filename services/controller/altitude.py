"""The control law (pure: no I/O, no clock; ``dt`` comes in as an argument).

Altitude: the original design's cascade. Outer P from the altitude error to a vertical
velocity setpoint (limited), inner PID from the velocity error to thrust, ``thrust = hover +
u``, clamped to [0.1, 0.8]. Added:

- tilt compensation: the collective is divided by ``cos(roll) cos(pitch)`` (bounded), so the
  vertical component of the thrust stays what the cascade asked for;
- the integrator is held while the vehicle is on the ground and while the thrust saturates
  (the PID's limits are the thrust clamp minus the hover thrust);
- an adaptive hover-thrust estimate: the integrator's content is moved into the hover estimate
  with a time constant, so ``hover + I`` (and therefore the loop) is unchanged while the hover
  estimate converges to the thrust that holds the vehicle (and survives a PID reset).

The horizontal loop is in ``horizontal.py``.

Sign conventions: NED, z down, ``vz`` positive down. Internally the vertical loop works in "up"
quantities so that a positive PID output means more thrust.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from services.controller.pid import PID

G = 9.80665


@dataclass
class AltitudeGains:
    """Gains and limits of the vertical cascade (units in the names)."""

    z_kp_1_s: float = 1.6  # outer loop: m/s of vertical speed setpoint per m of altitude error
    climb_max_m_s: float = 2.0  # vertical speed setpoint limit, up
    descent_max_m_s: float = 1.2  # vertical speed setpoint limit, down
    vz_kp: float = 0.30  # thrust per m/s of vertical speed error
    vz_ki: float = 0.20  # thrust per m of integrated vertical speed error (per s per m/s)
    vz_kd: float = 0.005  # thrust per m/s^2 (derivative of the measured vertical speed)
    vz_d_tau_s: float = 0.05  # low-pass time constant on that derivative
    i_limit: float = 0.25  # integrator clamp, thrust units
    thrust_min: float = 0.1
    thrust_max: float = 0.8
    hover_thrust: float = 0.5  # initial hover-thrust estimate
    hover_min: float = 0.2
    hover_max: float = 0.75
    hover_tau_s: float = 4.0  # time constant of the integrator -> hover estimate transfer; 0 = off
    tilt_cos_min: float = 0.7  # tilt compensation bound (at most 1/0.7 = 1.43x)

    def validate(self) -> None:
        for name in ("z_kp_1_s", "climb_max_m_s", "descent_max_m_s", "vz_kp"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"altitude gain {name} must be > 0, got {v!r}")
        for name in ("vz_ki", "vz_kd", "vz_d_tau_s", "i_limit", "hover_tau_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"altitude gain {name} must be >= 0, got {v!r}")
        if not 0.0 <= self.thrust_min < self.thrust_max <= 1.0:
            raise ValueError(f"thrust limits must satisfy 0 <= min < max <= 1, got "
                             f"{self.thrust_min}, {self.thrust_max}")
        if not self.thrust_min < self.hover_min <= self.hover_thrust <= self.hover_max < self.thrust_max:
            raise ValueError(
                f"hover thrust {self.hover_thrust} must lie within [{self.hover_min}, {self.hover_max}] "
                f"and inside the thrust limits ({self.thrust_min}, {self.thrust_max})"
            )
        if not 0.3 <= self.tilt_cos_min <= 1.0:
            raise ValueError(f"tilt_cos_min must be within [0.3, 1], got {self.tilt_cos_min}")


@dataclass
class AltitudeOutput:
    thrust: float
    vz_sp_ned_m_s: float
    u: float  # PID output (thrust units, before tilt compensation)
    hover_thrust: float
    tilt_factor: float
    saturated: int  # -1 / 0 / +1 thrust at the lower / no / upper limit


class AltitudeController:
    """Altitude (NED z) and vertical speed to collective thrust."""

    def __init__(self, gains: AltitudeGains | None = None) -> None:
        self.gains = gains or AltitudeGains()
        self.gains.validate()
        g = self.gains
        self.pid = PID(g.vz_kp, g.vz_ki, g.vz_kd, out_min=g.thrust_min - g.hover_thrust,
                       out_max=g.thrust_max - g.hover_thrust, i_limit=g.i_limit, d_tau_s=g.vz_d_tau_s)
        self.hover = g.hover_thrust
        self.last: AltitudeOutput | None = None

    def reset(self, vz_ned_m_s: float | None = None) -> None:
        """Forget the PID history; the hover estimate is kept."""
        self.pid.reset(0.0, None if vz_ned_m_s is None else -vz_ned_m_s)
        self.last = None

    def hover_estimate(self) -> float:
        """The thrust that holds the vehicle level without climbing or sinking, as far as the loop
        has learnt it: the hover estimate plus what the integrator still holds."""
        g = self.gains
        return min(g.hover_max, max(g.hover_min, self.hover + self.pid.integral))

    def vz_setpoint(self, z_sp_ned_m: float, z_ned_m: float, vz_ff_ned_m_s: float = 0.0) -> float:
        g = self.gains
        vz_sp = g.z_kp_1_s * (z_sp_ned_m - z_ned_m) + vz_ff_ned_m_s
        return max(-g.climb_max_m_s, min(g.descent_max_m_s, vz_sp))

    def update(
        self,
        z_sp_ned_m: float | None,
        z_ned_m: float,
        vz_ned_m_s: float,
        roll_rad: float,
        pitch_rad: float,
        dt_s: float,
        landed: bool = False,
        vz_sp_override_ned_m_s: float | None = None,
    ) -> AltitudeOutput:
        """One step. ``vz_sp_override`` bypasses the outer loop (velocity control, for landing)."""
        g = self.gains
        for name, v in (("z", z_ned_m), ("vz", vz_ned_m_s), ("roll", roll_rad), ("pitch", pitch_rad)):
            if not math.isfinite(v):
                raise ValueError(f"altitude controller input {name} is not finite: {v!r}")
        if vz_sp_override_ned_m_s is not None:
            vz_sp = max(-g.climb_max_m_s, min(g.descent_max_m_s, vz_sp_override_ned_m_s))
        else:
            if z_sp_ned_m is None or not math.isfinite(z_sp_ned_m):
                raise ValueError(f"altitude setpoint is not finite: {z_sp_ned_m!r}")
            vz_sp = self.vz_setpoint(z_sp_ned_m, z_ned_m)

        tilt = max(g.tilt_cos_min, math.cos(roll_rad) * math.cos(pitch_rad))
        # the PID's limits are the thrust clamp seen through tilt compensation and the hover offset
        self.pid.set_limits(g.thrust_min * tilt - self.hover, g.thrust_max * tilt - self.hover)
        # "up" quantities: climb rate = -vz
        u = self.pid.update(-vz_sp, -vz_ned_m_s, dt_s, hold_integrator=landed)
        raw = (self.hover + u) / tilt
        thrust = min(g.thrust_max, max(g.thrust_min, raw))
        sat = 1 if raw >= g.thrust_max - 1e-9 else (-1 if raw <= g.thrust_min + 1e-9 else 0)

        # hover estimate takes over the integrator's content (loop output unchanged)
        if g.hover_tau_s > 0 and not landed and sat == 0 and math.isfinite(dt_s) and 0 < dt_s < 0.2:
            want = self.pid.integral * min(1.0, dt_s / g.hover_tau_s)
            new_hover = min(g.hover_max, max(g.hover_min, self.hover + want))
            moved = new_hover - self.hover
            self.hover = new_hover
            self.pid.transfer_integral(moved)

        self.last = AltitudeOutput(thrust=thrust, vz_sp_ned_m_s=vz_sp, u=u, hover_thrust=self.hover,
                                   tilt_factor=1.0 / tilt, saturated=sat)
        return self.last
