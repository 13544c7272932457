"""Our estimate checked against PX4's own attitude (estimate_watch.AttitudeCrossCheck)."""

from __future__ import annotations

import math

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
