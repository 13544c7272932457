"""PX4's control allocation for a quadrotor X (pure): collective thrust and normalised torques to
motor commands 0..1 (src/modules/control_allocator, ActuatorEffectivenessMultirotor with PX4's
quad-X geometry, the "desaturation" of ControlAllocationPseudoInverse without airmode)."""

from __future__ import annotations

# PX4 quad-X motor order; normalised torque 1 moves each motor by MIX_RP (roll/pitch) or MIX_Y
# (yaw), as PX4's control allocation normalisation does
MIX_RP = 0.707
MIX_Y = 1.0


def mix(thrust: float, roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """Collective + torques -> motor commands 0..1. Saturation priority (PX4 without airmode):
    roll/pitch first (thrust is lowered at the top, roll/pitch scaled at the bottom), then yaw
    in whatever headroom is left."""
    r, p = roll * MIX_RP, pitch * MIX_RP
    # roll coefficients (-1, +1, +1, -1), pitch (+1, -1, +1, -1), yaw (+1, +1, -1, -1)
    a0, a1, a2, a3 = -r + p, r - p, r + p, -r - p
    hi = max(a0, a1, a2, a3)
    lo = min(a0, a1, a2, a3)
    t = thrust
    if hi - lo > 1.0:
        k = 1.0 / (hi - lo)
        a0, a1, a2, a3, hi, lo = a0 * k, a1 * k, a2 * k, a3 * k, hi * k, lo * k
    if t + hi > 1.0:
        t = 1.0 - hi
    if t + lo < 0.0:  # only when thrust is low: scale roll/pitch down instead of adding thrust
        t = max(t, 0.0)
        k = t / -lo
        a0, a1, a2, a3 = a0 * k, a1 * k, a2 * k, a3 * k
    u0, u1, u2, u3 = t + a0, t + a1, t + a2, t + a3
    y = yaw * MIX_Y
    if y > 0.0:
        y = min(y, 1.0 - u0, 1.0 - u1, u2, u3)
        y = max(y, 0.0)
    elif y < 0.0:
        y = max(y, -u0, -u1, u2 - 1.0, u3 - 1.0)
        y = min(y, 0.0)
    return (u0 + y, u1 + y, u2 - y, u3 - y)
