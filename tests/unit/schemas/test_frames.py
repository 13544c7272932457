"""The attitude conventions every service shares (schemas/frames.py). Pure."""

from __future__ import annotations

import math

import pytest

from schemas.frames import attitude, euler_to_quat, quat_to_euler


@pytest.mark.parametrize(("roll", "pitch", "yaw"), [(0.1, -0.2, 0.3), (-0.5, 0.4, -3.0), (0.0, 0.0, math.pi - 1e-3)])
def test_euler_round_trips_through_the_quaternion(roll, pitch, yaw):
    assert quat_to_euler(*euler_to_quat(roll, pitch, yaw)) == pytest.approx((roll, pitch, yaw), abs=1e-9)


def test_attitude_keeps_w_non_negative_and_gives_the_same_angles_for_either_sign():
    q = euler_to_quat(0.2, -0.1, 2.9)
    neg = tuple(-v for v in q)
    (qa, *ea), (qb, *eb) = attitude(*q), attitude(*neg)
    assert qa == pytest.approx(qb) and qa[0] >= 0
    assert ea == pytest.approx(eb) and ea == pytest.approx([0.2, -0.1, 2.9])
