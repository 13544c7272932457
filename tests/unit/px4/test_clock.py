"""PX4's clock as the bridge keeps it (services/px4/clock.py): pure, no I/O."""

from __future__ import annotations

from services.px4.clock import REBOOT_JUMP_US, SAME_LOOP_S, Px4Clock


def test_nothing_heard_is_time_zero():
    assert Px4Clock().now_us(10.0, 5_000_000_000) == 0


def test_a_sample_without_time_is_the_newest_imu_time_plus_at_most_one_loop():
    c = Px4Clock()
    c.on_sample(1_000_000, now_s=100.0)
    assert c.sample_us(100.004, 0) == 1_004_000
    assert c.sample_us(100.5, 0) == 1_000_000 + int(SAME_LOOP_S * 1e6)  # PX4 stalled: never ahead of it
    assert c.sample_us(99.0, 0) == 1_000_000  # a clock read before the sample: not before it


def test_without_timesync_now_extrapolates_the_newest_sample():
    c = Px4Clock()
    c.on_sample(2_000_000, now_s=50.0)
    assert c.now_us(50.25, 0) == 2_250_000


def test_the_clock_going_back_is_a_reboot_and_restarts_timesync():
    c = Px4Clock()
    c.on_sample(600_000_000, now_s=1.0)
    before = c.timesync
    assert not c.on_sample(600_000_000 - REBOOT_JUMP_US + 1, now_s=1.1)  # jitter, reordering: no reboot
    assert c.on_sample(5_000, now_s=2.0)
    assert c.reboots == 1 and c.timesync is not before
    assert c.now_us(2.0, 0) == 5_000
