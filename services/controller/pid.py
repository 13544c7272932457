"""A PID controller for the cascade (pure: no clock, ``dt`` is an argument).

- Derivative on the measurement, not on the error, so a setpoint step gives no derivative kick;
  the derivative goes through a first-order low-pass (time constant ``d_tau_s``).
- Output limits; anti-windup by conditional integration (the integrator does not move further
  into a saturated direction) and an integrator clamp; the caller can also hold the integrator
  (vehicle on the ground, an outer saturation).
- The integrator is kept in output units (``ki`` already applied), so limits and transfers (the
  hover-thrust estimate takes over from it) are in the same unit as the output.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass
class PIDTerms:
    """What the last update produced, for status and tests."""

    p: float = 0.0
    i: float = 0.0
    d: float = 0.0
    feedforward: float = 0.0
    unclamped: float = 0.0
    output: float = 0.0
    saturated: int = 0  # -1 at the lower limit, +1 at the upper, 0 inside
    integrating: bool = False


class PID:
    """``u = kp e + I + kd * d(-measurement)/dt (low-passed) + feedforward``, clamped.

    ``e = setpoint - measurement``. ``I`` integrates ``ki e dt`` unless held or winding up.
    """

    def __init__(
        self,
        kp: float,
        ki: float = 0.0,
        kd: float = 0.0,
        out_min: float = -math.inf,
        out_max: float = math.inf,
        i_limit: float = math.inf,
        d_tau_s: float = 0.0,
    ) -> None:
        for name, v in (("kp", kp), ("ki", ki), ("kd", kd), ("d_tau_s", d_tau_s)):
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"PID {name} must be finite and >= 0, got {v!r}")
        if not out_min < out_max:
            raise ValueError(f"PID out_min {out_min} must be below out_max {out_max}")
        if not i_limit >= 0:
            raise ValueError(f"PID i_limit must be >= 0, got {i_limit!r}")
        self.kp = kp
        self.ki = ki
        self.kd = kd
        self.out_min = out_min
        self.out_max = out_max
        self.i_limit = i_limit
        self.d_tau_s = d_tau_s
        self.integral = 0.0
        self._last_meas: float | None = None
        self._d_filt = 0.0
        self.terms = PIDTerms()

    def set_limits(self, out_min: float, out_max: float) -> None:
        """Change the output limits (e.g. thrust limits that move with the hover estimate)."""
        if not out_min < out_max:
            raise ValueError(f"PID out_min {out_min} must be below out_max {out_max}")
        self.out_min = out_min
        self.out_max = out_max

    def reset(self, integral: float = 0.0, measurement: float | None = None) -> None:
        """Forget the history: integrator to ``integral``, derivative restarts from ``measurement``."""
        self.integral = max(-self.i_limit, min(self.i_limit, integral))
        self._last_meas = measurement
        self._d_filt = 0.0
        self.terms = PIDTerms()

    def update(
        self,
        setpoint: float,
        measurement: float,
        dt: float,
        hold_integrator: bool = False,
        feedforward: float = 0.0,
    ) -> float:
        """One step. A non-positive or non-finite ``dt`` neither integrates nor differentiates."""
        if not (math.isfinite(setpoint) and math.isfinite(measurement) and math.isfinite(feedforward)):
            raise ValueError(f"PID input not finite: sp={setpoint!r} meas={measurement!r} ff={feedforward!r}")
        good_dt = math.isfinite(dt) and dt > 0.0
        error = setpoint - measurement
        p = self.kp * error

        # derivative on measurement, low-passed; no derivative on the first sample
        if good_dt and self._last_meas is not None and self.kd > 0.0:
            raw = -(measurement - self._last_meas) / dt
            alpha = dt / (self.d_tau_s + dt) if self.d_tau_s > 0 else 1.0
            self._d_filt += alpha * (raw - self._d_filt)
        if good_dt or self._last_meas is None:
            self._last_meas = measurement
        d = self.kd * self._d_filt

        # conditional integration: only if that does not push further into saturation
        integrating = False
        i_new = self.integral
        if good_dt and not hold_integrator and self.ki > 0.0:
            candidate = max(-self.i_limit, min(self.i_limit, self.integral + self.ki * error * dt))
            u_candidate = p + candidate + d + feedforward
            winding_up = (u_candidate > self.out_max and candidate > self.integral) or (
                u_candidate < self.out_min and candidate < self.integral
            )
            if not winding_up:
                i_new = candidate
                integrating = True
        self.integral = i_new

        unclamped = p + self.integral + d + feedforward
        out = min(self.out_max, max(self.out_min, unclamped))
        sat = 1 if unclamped > self.out_max else (-1 if unclamped < self.out_min else 0)
        self.terms = PIDTerms(p=p, i=self.integral, d=d, feedforward=feedforward, unclamped=unclamped,
                              output=out, saturated=sat, integrating=integrating)
        return out

    def transfer_integral(self, amount: float) -> None:
        """Move ``amount`` (output units) out of the integrator (someone else now supplies it)."""
        self.integral = max(-self.i_limit, min(self.i_limit, self.integral - amount))
