"""The control law (pure: no I/O, no clock; ``dt`` comes in as an argument).

Altitude: the original design's cascade, in acceleration units so that it fits any vehicle.
Outer P from the altitude error to a vertical velocity setpoint (limited); inner PID from the
velocity error to a vertical acceleration ``a`` (m/s^2, up); the collective

    thrust = hover * (1 + a / g) / (cos(roll) cos(pitch))

clamped to [0.1, 0.8], ``hover`` the thrust that holds the vehicle. Since a vehicle's
acceleration is ``g (thrust / hover - 1)``, the loop's gain is the same on every vehicle (the
former law, ``thrust = hover + u`` with the gains in thrust units, had a loop gain proportional
to ``1 / hover``: tuned at hover 0.5, a vehicle hovering at 0.7 flew it at 0.7 of its gain).
Added:

- tilt compensation: the collective is divided by ``cos(roll) cos(pitch)`` (bounded), so the
  vertical component of the thrust stays what the cascade asked for;
- the integrator is held while the vehicle is on the ground and while the thrust saturates
  (the PID's limits are the thrust clamp seen through the hover and the tilt);
- the hover thrust: the estimator's identified one when the caller passes it
  (``hover_thrust_hint``; bumpless: the integrator gives up what the new hover supplies, so the
  thrust does not jump, only the loop's zero point and gain move), else an adaptive estimate: the
  integrator's content is moved into the hover with a time constant, so ``hover (1 + I / g)``
  (and therefore the loop) is unchanged while the hover converges to the thrust that holds the
  vehicle (and survives a PID reset).

The gains: ``AltitudeGains.vz_p_acc_1_s`` and its siblings, in m/s^2; the former thrust-unit
names (``vz_kp``, ``vz_ki``, ``vz_kd``, ``i_limit``), as tuned at hover thrust 0.5, are still read
(a parameter file written for them) and converted (x g / 0.5): on SIH's default vehicle (hover
0.49) the loop is the one it was.

The horizontal loop is in ``horizontal.py``.

Sign conventions: NED, z down, ``vz`` positive down. Internally the vertical loop works in "up"
quantities so that a positive PID output means more thrust.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from services.controller.pid import PID

G = 9.80665
# the hover thrust at which the former thrust-unit gains were tuned (SIH's default vehicle: 0.49):
# a thrust-unit gain k is the acceleration gain k * g / LEGACY_HOVER_THRUST
LEGACY_HOVER_THRUST = 0.5
_LEGACY = G / LEGACY_HOVER_THRUST


@dataclass
class AltitudeGains:
    """Gains and limits of the vertical cascade (units in the names)."""

    z_kp_1_s: float = 1.6  # outer loop: m/s of vertical speed setpoint per m of altitude error
    climb_max_m_s: float = 2.0  # vertical speed setpoint limit, up
    descent_max_m_s: float = 1.2  # vertical speed setpoint limit, down
    # the vertical-speed PID, in acceleration (the same loop on every vehicle); the values are the
    # former thrust-unit gains (0.30, 0.20, 0.005, 0.25 at hover 0.5) times g / 0.5
    vz_p_acc_1_s: float = 0.30 * _LEGACY  # m/s^2 per m/s of vertical speed error (5.88)
    vz_i_acc_1_s2: float = 0.20 * _LEGACY  # m/s^2 per m of integrated vertical speed error (3.92)
    vz_d_acc: float = 0.005 * _LEGACY  # m/s^2 per m/s^2 (derivative of the measured vertical speed) (0.098)
    vz_d_tau_s: float = 0.05  # low-pass time constant on that derivative
    vz_i_limit_m_s2: float = 0.25 * _LEGACY  # integrator clamp (4.90)
    # the former names, thrust units as tuned at hover thrust 0.5 (a parameter file written for
    # them): when set, each replaces its acceleration twin above (x g / 0.5)
    vz_kp: float | None = None  # thrust per m/s
    vz_ki: float | None = None  # thrust per m
    vz_kd: float | None = None  # thrust per m/s^2
    i_limit: float | None = None  # thrust
    thrust_min: float = 0.1
    thrust_max: float = 0.8
    hover_thrust: float = 0.5  # initial hover-thrust estimate (until the estimator's identification says)
    hover_min: float = 0.15  # the hover estimate's bounds (and the hint's): thrust-to-weight 1.33 .. 6.7
    hover_max: float = 0.75
    hover_tau_s: float = 4.0  # time constant of the integrator -> hover estimate transfer; 0 = off
    tilt_cos_min: float = 0.7  # tilt compensation bound (at most 1/0.7 = 1.43x)

    def accel_gains(self) -> tuple[float, float, float, float]:
        """(kp 1/s, ki 1/s^2, kd, integrator limit m/s^2) of the PID in acceleration units: a
        former thrust-unit name, when set, in place of its twin."""

        def pick(new: float, legacy: float | None) -> float:
            return new if legacy is None else legacy * _LEGACY

        return (pick(self.vz_p_acc_1_s, self.vz_kp), pick(self.vz_i_acc_1_s2, self.vz_ki),
                pick(self.vz_d_acc, self.vz_kd), pick(self.vz_i_limit_m_s2, self.i_limit))

    def validate(self) -> None:
        for name in ("z_kp_1_s", "climb_max_m_s", "descent_max_m_s", "vz_p_acc_1_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"altitude gain {name} must be > 0, got {v!r}")
        for name in ("vz_i_acc_1_s2", "vz_d_acc", "vz_d_tau_s", "vz_i_limit_m_s2", "hover_tau_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"altitude gain {name} must be >= 0, got {v!r}")
        for name in ("vz_kp", "vz_ki", "vz_kd", "i_limit"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and (v > 0 if name == "vz_kp" else v >= 0)):
                raise ValueError(f"altitude gain {name} (thrust units at hover 0.5) must be "
                                 f"{'>' if name == 'vz_kp' else '>='} 0, got {v!r}")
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
    u: float  # PID output as thrust (hover * a / g, before tilt compensation)
    hover_thrust: float
    tilt_factor: float
    saturated: int  # -1 / 0 / +1 thrust at the lower / no / upper limit
    accel_up_m_s2: float = 0.0  # the PID output: vertical acceleration asked for, m/s^2 up


class AltitudeController:
    """Altitude (NED z) and vertical speed to collective thrust."""

    def __init__(self, gains: AltitudeGains | None = None) -> None:
        self.gains = gains or AltitudeGains()
        self.gains.validate()
        g = self.gains
        kp, ki, kd, ilim = g.accel_gains()
        self.hover = g.hover_thrust
        self.pid = PID(kp, ki, kd, out_min=G * (g.thrust_min / self.hover - 1.0),
                       out_max=G * (g.thrust_max / self.hover - 1.0), i_limit=ilim, d_tau_s=g.vz_d_tau_s)
        self.hinted = False  # the hover thrust is the caller's hint (the estimator's identification)
        self.last: AltitudeOutput | None = None

    def reset(self, vz_ned_m_s: float | None = None) -> None:
        """Forget the PID history; the hover estimate is kept."""
        self.pid.reset(0.0, None if vz_ned_m_s is None else -vz_ned_m_s)
        self.last = None

    def hover_estimate(self) -> float:
        """The thrust that holds the vehicle level without climbing or sinking, as far as the loop
        has learnt it: the hover estimate plus what the integrator still holds."""
        g = self.gains
        return min(g.hover_max, max(g.hover_min, self.hover * (1.0 + self.pid.integral / G)))

    def vz_setpoint(self, z_sp_ned_m: float, z_ned_m: float, vz_ff_ned_m_s: float = 0.0) -> float:
        g = self.gains
        vz_sp = g.z_kp_1_s * (z_sp_ned_m - z_ned_m) + vz_ff_ned_m_s
        return max(-g.climb_max_m_s, min(g.descent_max_m_s, vz_sp))

    def _move_hover(self, new_hover: float) -> None:
        """The hover becomes ``new_hover``; the integrator keeps ``hover (1 + I / g)`` (bumpless)."""
        held = self.hover * (1.0 + self.pid.integral / G)
        self.hover = new_hover
        lim = self.pid.i_limit
        self.pid.integral = max(-lim, min(lim, G * (held / new_hover - 1.0)))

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
        hover_thrust_hint: float | None = None,
    ) -> AltitudeOutput:
        """One step. ``vz_sp_override`` bypasses the outer loop (velocity control, for landing).
        ``hover_thrust_hint``: the vehicle's hover thrust as identified in flight (the estimator's
        ``EstimatorState.vehicle.hover_thrust`` once converged); finite, it is the hover (within
        ``hover_min``..``hover_max``, bumpless) and the adaptive estimate rests; None or NaN: the
        adaptive estimate carries on from where the hint left it."""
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
        hinted = hover_thrust_hint is not None and math.isfinite(hover_thrust_hint)
        if hinted:
            new_hover = min(g.hover_max, max(g.hover_min, hover_thrust_hint))
            if new_hover != self.hover:
                self._move_hover(new_hover)
        self.hinted = hinted

        tilt = max(g.tilt_cos_min, math.cos(roll_rad) * math.cos(pitch_rad))
        h = self.hover
        # the PID's limits: the thrust clamp seen through tilt compensation and the hover
        self.pid.set_limits(G * (g.thrust_min * tilt / h - 1.0), G * (g.thrust_max * tilt / h - 1.0))
        # "up" quantities: climb rate = -vz
        a = self.pid.update(-vz_sp, -vz_ned_m_s, dt_s, hold_integrator=landed)
        raw = h * (1.0 + a / G) / tilt
        thrust = min(g.thrust_max, max(g.thrust_min, raw))
        sat = 1 if raw >= g.thrust_max - 1e-9 else (-1 if raw <= g.thrust_min + 1e-9 else 0)

        # without a hint the hover estimate takes over the integrator's content (loop output unchanged)
        if (not hinted and g.hover_tau_s > 0 and not landed and sat == 0 and math.isfinite(dt_s)
                and 0 < dt_s < 0.2):
            want = h * self.pid.integral / G * min(1.0, dt_s / g.hover_tau_s)
            new_hover = min(g.hover_max, max(g.hover_min, h + want))
            if new_hover != h:
                self._move_hover(new_hover)

        self.last = AltitudeOutput(thrust=thrust, vz_sp_ned_m_s=vz_sp, u=h * a / G, hover_thrust=self.hover,
                                   tilt_factor=1.0 / tilt, saturated=sat, accel_up_m_s2=a)
        return self.last
