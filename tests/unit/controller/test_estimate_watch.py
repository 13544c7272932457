"""Our estimate checked against PX4's own attitude (estimate_watch.AttitudeCrossCheck)."""

from __future__ import annotations

import math

import pytest

from services.controller.estimate_watch import AttitudeCrossCheck

D = math.radians


def test_a_gap_beyond_the_limit_for_the_window_is_said_with_both_attitudes():
    c = AttitudeCrossCheck(D(15), 0.5)
    said = ""
    t = 0.0
    while t < 1.0 and not said:
        c.px4(t, D(2), D(-1))
        said = c.step(t, D(25), D(-1))  # ours 23 deg off in roll
        t += 0.02
    assert said and 0.5 <= t <= 0.56
    assert "roll 25, pitch -1 deg" in said and "PX4's (roll 2, pitch -1 deg)" in said and "15 deg" in said


def test_a_short_or_small_gap_is_not_a_loss():
    c = AttitudeCrossCheck(D(15), 0.5)
    for k in range(100):  # 2 s: 14 deg apart throughout, and 30 deg apart for 0.4 s of it
        t = k * 0.02
        c.px4(t, 0.0, 0.0)
        gap = D(30) if 20 <= k < 40 else D(14)
        assert c.step(t, 0.0, gap) == ""
    assert c.worst_rad == D(30)


def test_without_a_fresh_px4_attitude_nothing_is_judged():
    c = AttitudeCrossCheck(D(15), 0.5, max_age_s=0.5)
    assert c.step(0.0, D(40), 0.0) == ""  # PX4 never said
    c.px4(0.0, 0.0, 0.0)
    c.px4(0.1, math.nan, 0.0)  # ignored
    for k in range(60):
        assert c.step(0.6 + k * 0.02, D(40), 0.0) == ""  # PX4's is 0.6 s old and more


def test_px4s_tilt_error_is_measured_at_the_same_instant_and_low_passed():
    """PX4's attitude 1 deg more roll than ours at every instant, while both swing by 10 deg at
    2 Hz and PX4's samples come at 50 Hz, 3 ms off our 250 Hz grid: the offset is the 1 deg, not
    the swing (compared at the same PX4 time)."""
    from services.controller.estimate_watch import Px4TiltOffset

    off = Px4TiltOffset(tau_s=0.5, max_rad=D(3))

    def swing(t_us):
        return D(10) * math.sin(2 * math.pi * 2.0 * t_us / 1e6)

    for k in range(2500):  # 10 s
        t = k * 4000
        off.ours(t, swing(t), -0.5 * swing(t))
        if k % 5 == 0 and k > 0:
            tp = t - 3000
            off.px4(tp, swing(tp) + D(1), -0.5 * swing(tp) - D(0.5))
    assert math.degrees(off.roll_rad) == pytest.approx(1.0, abs=0.05)
    assert math.degrees(off.pitch_rad) == pytest.approx(-0.5, abs=0.05)


def test_px4s_tilt_offset_is_bounded_and_a_reboot_starts_it_again():
    from services.controller.estimate_watch import Px4TiltOffset

    off = Px4TiltOffset(tau_s=0.1, max_rad=D(3))
    for k in range(500):
        t = 10_000_000 + k * 4000
        off.ours(t, 0.0, 0.0)
        off.px4(t, D(20), 0.0)  # 20 deg apart: no wander (the cross-check judges it)
    assert off.roll_rad == pytest.approx(D(3))
    off.ours(1000, 0.0, 0.0)  # PX4's clock back at 1 ms: rebooted
    assert off.roll_rad == 0.0
    off.px4(900_000, D(1), 0.0)  # nothing of ours near that instant: ignored
    assert off.roll_rad == 0.0
