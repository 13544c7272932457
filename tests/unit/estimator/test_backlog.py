"""The backlog detector: samples queued while the estimator was stopped are told from news."""

import itertools

import pytest

from services.estimator.backlog import BacklogDetector


def test_a_steady_link_is_never_backlog_whatever_the_clock_offset():
    d = BacklogDetector(window_s=4.0)
    offset_us = -3_700_000  # the bridge host's clock 3.7 s ahead of ours
    lags = [d.lag_s(t + 400, t - offset_us) for t in range(0, 10_000_000, 4000)]  # 250 Hz, 0.4 ms latency
    assert max(lags) < 1e-9


def test_samples_queued_through_a_stall_are_backlog_until_caught_up():
    d = BacklogDetector(window_s=4.0)
    for t in range(0, 2_000_000, 4000):
        d.lag_s(t + 500, t)
    # stopped 0.4 s: the samples received meanwhile are processed at 20 x real time afterwards
    start = 2_400_000
    lags = [d.lag_s(start + i * 200, 2_000_000 + i * 4000) for i in range(100)]
    assert lags[0] == pytest.approx(0.4, abs=1e-3)
    assert all(a > b for a, b in itertools.pairwise(lags))  # catching up
    assert lags[-1] < 0.03


def test_a_slow_drift_of_the_offset_is_followed():
    d = BacklogDetector(window_s=4.0)
    lags = [d.lag_s(t + 500 + t // 1000, t) for t in range(0, 20_000_000, 4000)]  # 1 ms per second of drift
    assert max(lags) < 0.005


def test_without_a_receive_time_nothing_is_backlog():
    assert BacklogDetector().lag_s(10_000_000, 0) == 0.0
    with pytest.raises(ValueError):
        BacklogDetector(window_s=0)
