"""The horizontal position loop: directions in the heading frame, tilt limit, anti-windup; closed
loop on a point mass with drag and a steady push."""

from __future__ import annotations

import math

import pytest

from services.controller.altitude import G
from services.controller.horizontal import HorizontalGains, HorizontalHold


def test_position_hold_tilts_toward_the_setpoint_in_the_heading_frame():
    h = HorizontalHold()
    h.reset(0.0, 0.0)
    # vehicle 1 m south of the setpoint (x = -1), heading north: must go forward = nose down
    roll, pitch = h.update(-1.0, 0.0, 0.0, 0.0, yaw_rad=0.0, dt_s=0.02)
    assert pitch < 0 and abs(roll) < 1e-9
    h.reset(0.0, 0.0)
    # vehicle 1 m west of the setpoint (y = -1): must go east = right wing down
    roll, pitch = h.update(0.0, -1.0, 0.0, 0.0, yaw_rad=0.0, dt_s=0.02)
    assert roll > 0 and abs(pitch) < 1e-9
    h.reset(0.0, 0.0)
    # heading east, vehicle west of the setpoint: east is forward now
    roll, pitch = h.update(0.0, -1.0, 0.0, 0.0, yaw_rad=math.pi / 2, dt_s=0.02)
    assert pitch < 0 and abs(roll) < 1e-9


def test_position_hold_tilt_limited():
    h = HorizontalHold()
    h.reset(0.0, 0.0)
    roll, pitch = h.update(-100.0, -100.0, -5.0, -5.0, 0.0, 0.02)
    assert math.hypot(roll, pitch) <= h.gains.tilt_max_rad + 1e-12


def test_position_hold_closed_loop_returns_to_the_setpoint():
    h = HorizontalHold()
    h.reset(0.0, 0.0)
    x, vx, y, vy = 2.0, 0.0, -1.0, 0.0
    dt = 0.02
    for _ in range(1500):
        roll, pitch = h.update(x, y, vx, vy, 0.0, dt)
        ax = -G * math.tan(pitch) - 0.3 * vx + 0.2  # drag and a steady push (wind)
        ay = G * math.tan(roll) - 0.3 * vy
        vx += ax * dt
        vy += ay * dt
        x += vx * dt
        y += vy * dt
    assert abs(x) < 0.05 and abs(y) < 0.05


def test_position_hold_does_not_wind_up_against_the_combined_tilt_limit():
    # 30 s held 10 m off the setpoint in x and y (a tether, a wall of wind): each axis' PID stays
    # inside its own limit, but the combined tilt clamp (15 degrees here) is active; the
    # integrators must not grow
    h = HorizontalHold(HorizontalGains(tilt_max_rad=0.26))
    h.reset(0.0, 0.0)
    for _ in range(1500):
        roll, pitch = h.update(-10.0, -10.0, 0.0, 0.0, 0.0, 0.02)
    assert h.tilt_clamped
    assert math.hypot(roll, pitch) == pytest.approx(h.gains.tilt_max_rad)
    assert max(abs(i) for i in h.integrals) < 1.0  # the clamp would allow 2.5 m/s^2
    # back over the setpoint: the tilt goes away instead of staying at the limit
    roll, pitch = h.update(0.0, 0.0, 0.0, 0.0, 0.0, 0.02)
    assert math.hypot(roll, pitch) < 0.5 * h.gains.tilt_max_rad
    assert not h.tilt_clamped


def test_on_the_way_the_integrators_wait_for_the_arrival():
    # 5 m off: the speed is limited (a move), and the velocity lag of the transit is not gathered
    h = HorizontalHold()
    h.reset(0.0, 0.0)
    for _ in range(100):
        h.update(-5.0, 0.0, 0.5, 0.0, 0.0, 0.02)
    assert h.integrals == (0.0, 0.0)
    for _ in range(100):  # arrived (inside the linear zone): integrating again
        h.update(-0.3, 0.0, 0.0, 0.0, 0.0, 0.02)
    assert h.integrals[0] > 0.0


def test_position_hold_integrates_freely_below_the_tilt_limit():
    # a small steady push: the integrators take it over (the clamp anti-windup does not hold them)
    h = HorizontalHold()
    h.reset(0.0, 0.0)
    for _ in range(500):
        h.update(-0.2, 0.0, 0.0, 0.0, 0.0, 0.02)
    assert not h.tilt_clamped
    g = h.gains
    assert h.integrals[0] == pytest.approx(g.vel_ki_1_s2 * g.pos_kp_1_s * 0.2 * 10.0, rel=1e-6)  # ki * vx_sp * 10 s
