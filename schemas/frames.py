"""Attitude conventions shared by every service: quaternions (w, x, y, z) rotating body FRD into
NED, and Euler angles in PX4's ZYX convention (matrix::Eulerf: roll about x, pitch about y,
yaw about z, applied yaw first). Pure functions."""

from __future__ import annotations

import math


def quat_to_euler(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in rad of a unit quaternion; pitch clamped at +-90 degrees."""
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = 2.0 * (w * y - z * x)
    pitch = math.asin(1.0 if s > 1.0 else -1.0 if s < -1.0 else s)
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def euler_to_quat(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """The unit quaternion (w, x, y, z) of ZYX Euler angles in rad."""
    cr, sr = math.cos(roll * 0.5), math.sin(roll * 0.5)
    cp, sp = math.cos(pitch * 0.5), math.sin(pitch * 0.5)
    cy, sy = math.cos(yaw * 0.5), math.sin(yaw * 0.5)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def attitude(w: float, x: float, y: float, z: float) -> tuple[tuple[float, float, float, float], float, float, float]:
    """A quaternion as the stack publishes it: ``(q_wxyz, roll, pitch, yaw)`` with ``w >= 0`` (q and
    -q are the same rotation; PX4 and SIH send either sign) and its Euler angles in rad."""
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    roll, pitch, yaw = quat_to_euler(w, x, y, z)
    return (w, x, y, z), roll, pitch, yaw
