"""Small maths of PX4's multicopter controllers (pure): PX4's ControlMath
(src/modules/mc_pos_control/PositionControl/ControlMath.cpp) and its first-order low-pass
(src/lib/mathlib/math/filter/AlphaFilter.hpp)."""

from __future__ import annotations

import math


def clip(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


def lowpass_alpha(cutoff_hz: float, dt: float) -> float:
    """First-order low-pass gain for one step of ``dt`` (1 when the cutoff is off or above Nyquist)."""
    if cutoff_hz <= 0.0 or cutoff_hz * dt >= 0.5:
        return 1.0
    return dt / (dt + 1.0 / (2.0 * math.pi * cutoff_hz))


def level(q_wxyz) -> tuple[float, float, float, float]:
    """The attitude with roll and pitch removed (same yaw)."""
    qw, _qx, _qy, qz = q_wxyz
    n = math.hypot(qw, qz) or 1.0
    return (qw / n, 0.0, 0.0, qz / n)


def bodyz_to_attitude(thr_ned, yaw: float) -> tuple[float, float, float, float]:
    """PX4 ControlMath::bodyzToAttitude: body z along -thrust, heading from yaw."""
    tx, ty, tz = thr_ned
    n = math.sqrt(tx * tx + ty * ty + tz * tz)
    if n < 1e-6:
        zx, zy, zz = 0.0, 0.0, 1.0
    else:
        zx, zy, zz = -tx / n, -ty / n, -tz / n
    # y_C = (-sin yaw, cos yaw, 0); body_x = y_C x body_z
    ycx, ycy = -math.sin(yaw), math.cos(yaw)
    bx = (ycy * zz, -ycx * zz, ycx * zy - ycy * zx)
    if zz < 0.0:
        bx = (-bx[0], -bx[1], -bx[2])
    nb = math.sqrt(bx[0] ** 2 + bx[1] ** 2 + bx[2] ** 2)
    bx = (0.0, 0.0, 1.0) if nb < 1e-06 else (bx[0] / nb, bx[1] / nb, bx[2] / nb)
    # body_y = body_z x body_x
    by = (zy * bx[2] - zz * bx[1], zz * bx[0] - zx * bx[2], zx * bx[1] - zy * bx[0])
    return dcm_to_quat(bx, by, (zx, zy, zz))


def dcm_to_quat(c0, c1, c2) -> tuple[float, float, float, float]:
    """Quaternion from a rotation matrix given by its columns (body axes in NED)."""
    r00, r10, r20 = c0
    r01, r11, r21 = c1
    r02, r12, r22 = c2
    tr = r00 + r11 + r22
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        q = (0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s)
    elif r00 > r11 and r00 > r22:
        s = math.sqrt(1.0 + r00 - r11 - r22) * 2.0
        q = ((r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s)
    elif r11 > r22:
        s = math.sqrt(1.0 + r11 - r00 - r22) * 2.0
        q = ((r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s)
    else:
        s = math.sqrt(1.0 + r22 - r00 - r11) * 2.0
        q = ((r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s)
    if q[0] < 0.0:
        q = (-q[0], -q[1], -q[2], -q[3])
    return q
