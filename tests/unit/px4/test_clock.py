"""PX4's clock as a host sees it (services/px4/clock.py): the reboot rule, the mapping from the
samples seen (the newest alone, or the least delayed over a window), TIMESYNC. Pure."""

from __future__ import annotations

from services.px4.clock import REBOOT_JUMP_US, SAME_LOOP_US, Px4Clock, TimesyncEstimator, clock_went_back

WALL0 = 1_700_000_000_000_000  # a host wall-clock time, µs


def _answer(ts: TimesyncEstimator, host_ns: int, rtt_ns: int, offset_ns: int) -> None:
    _, ts1 = ts.request(host_ns)
    ts.on_timesync(host_ns + rtt_ns // 2 - offset_ns, ts1, host_ns + rtt_ns)


def test_the_clock_going_back_more_than_a_second_is_a_reboot():
    assert not clock_went_back(None, 0)  # the first sample
    assert not clock_went_back(5_000_000, 5_000_000 - REBOOT_JUMP_US)  # jitter, reordering
    assert clock_went_back(5_000_000, 5_000_000 - REBOOT_JUMP_US - 1)


def test_a_time_no_px4_clock_shows_is_ignored_never_mapped():
    c = Px4Clock()
    c.observe(1_000_000, WALL0)
    assert not c.observe(2 ** 64 - 1, WALL0 + 4_000) and not c.observe(0, WALL0 + 8_000)
    assert c.implausible == 2 and c.reboots == 0
    assert c.now_us(WALL0 + 10_000) == 1_010_000  # still the mapping of the good sample


def test_nothing_heard_is_time_zero():
    assert Px4Clock().now_us(WALL0) == 0
    assert Px4Clock(timesync=True).now_us(WALL0) == 0


def test_a_sample_without_time_is_the_newest_imu_time_plus_at_most_one_loop():
    c = Px4Clock()
    c.observe(1_000_000, WALL0)
    assert c.sample_us(WALL0 + 4_000) == 1_004_000
    assert c.sample_us(WALL0 + 500_000) == 1_000_000 + SAME_LOOP_US  # PX4 stalled: never ahead of it
    assert c.sample_us(WALL0 - 1_000) == 1_000_000  # a clock read before the sample: not before it


def test_without_timesync_now_extrapolates_the_newest_sample_never_before_it():
    c = Px4Clock()
    c.observe(2_000_000, WALL0)
    assert c.now_us(WALL0 + 250_000) == 2_250_000
    assert c.now_us(WALL0 - 10_000) == 2_000_000
    c.observe(2_004_000, WALL0 + 10_000)  # the newest pair wins (window 0)
    assert c.now_us(WALL0 + 20_000) == 2_014_000


def test_over_a_window_the_least_delayed_sample_maps():
    c = Px4Clock(offset_window_us=5_000_000)
    c.observe(1_000_000, 101_000_500)  # 500 us late
    c.observe(1_004_000, 101_004_100)  # 100 us late: the best so far
    c.observe(1_008_000, 101_009_000)
    assert c.offset_us == 100_000_100 and c.now_us(101_010_100) == 1_010_000
    c.observe(6_100_000, 106_100_900)  # the best one left the window
    assert c.offset_us == 100_000_900


def test_a_reboot_restarts_the_mapping_and_timesync():
    c = Px4Clock(offset_window_us=5_000_000, timesync=True)
    c.observe(600_000_000, WALL0)
    _answer(c.timesync, WALL0 * 1000, 100_000, (WALL0 - 600_000_000) * 1000)
    before = c.timesync
    assert c.now_us(WALL0) == 600_000_000
    assert not c.observe(600_000_000 - REBOOT_JUMP_US + 1, WALL0 + 100_000)  # jitter, reordering: no reboot
    assert c.observe(5_000, WALL0 + 200_000)
    assert c.reboots == 1 and c.timesync is not before and c.timesync.offset_ns is None
    assert c.now_us(WALL0 + 200_000) == 5_000 and c.offset_us == WALL0 + 195_000


def test_timesync_wins_once_px4_answered():
    c = Px4Clock(timesync=True)
    c.observe(1_000_000, WALL0 + 3_000)  # this sample arrived 3 ms late
    tc1, ts1 = c.request(WALL0 * 1000)
    assert tc1 == 0
    assert c.on_timesync(1_000_000_000 + 50_000, ts1, WALL0 * 1000 + 100_000) is None  # 100 us RTT
    assert c.now_us(WALL0 + 10_000) == 1_010_000
    assert c.on_timesync(0, 77, WALL0 * 1000) == (WALL0 * 1000, 77)  # PX4's own request answered


def test_timesync_offset_from_the_lowest_rtt_and_answers_px4s_requests():
    ts = TimesyncEstimator()
    host0 = 1_700_000_000_000_000_000
    offset = host0 - 5_000_000_000  # PX4 booted 5 s before host0
    for i, rtt in enumerate((4_000_000, 400_000, 2_000_000)):
        sent = host0 + i * 1_000_000_000
        tc1, ts1 = ts.request(sent)
        assert tc1 == 0 and ts1 == sent
        px4 = sent + rtt // 2 - offset + (100_000 if rtt > 500_000 else 0)  # asymmetry on slow answers
        assert ts.on_timesync(px4, ts1, sent + rtt) is None
    assert ts.rtt_ns == 400_000 and ts.offset_ns == offset
    assert ts.px4_us(host0 // 1000) == 5_000_000
    # an answer to a request we never sent is ignored
    assert ts.on_timesync(123, 456, host0) is None and ts.answered == 3
    # PX4's own request gets (our time, its ts1) back
    assert ts.on_timesync(0, 999, host0) == (host0, 999)


def test_timesync_window_and_pending_limits_are_the_ones_given():
    ts = TimesyncEstimator(window=2, max_pending=3)
    host0, off = 1_700_000_000_000_000_000, 1_000_000_000
    _answer(ts, host0, 100_000, off)  # best RTT, then pushed out of the 2-answer window
    _answer(ts, host0 + 10**9, 900_000, off + 1_000)
    assert ts.rtt_ns == 100_000
    _answer(ts, host0 + 2 * 10**9, 800_000, off + 2_000)
    assert ts.rtt_ns == 800_000 and ts.offset_ns == off + 2_000
    first = ts.request(host0 + 3 * 10**9)[1]
    for i in range(3):
        ts.request(host0 + (4 + i) * 10**9)
    ts.on_timesync(5, first, first + 1000)  # its request is no longer among the last 3 pending
    assert ts.answered == 3


def test_timesync_restarts_after_the_host_clock_steps():
    ts = TimesyncEstimator()
    host0, off = 1_700_000_000_000_000_000, 1_000_000_000
    _answer(ts, host0, 100_000, off)  # a very good answer that would otherwise win for 10 answers
    step = -3_000_000_000  # the host clock steps back 3 s
    _answer(ts, host0 + 10**9 + step, 2_000_000, off + step)
    assert ts.offset_ns == off + step and ts.steps == 1
    _answer(ts, host0 + 2 * 10**9 + step, 1_000_000, off + step + 100_000)
    assert ts.offset_ns == off + step + 100_000 and ts.steps == 1  # ordinary jitter: no restart
