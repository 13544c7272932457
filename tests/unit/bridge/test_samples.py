"""What both links do alike to PX4's samples (samples.py): the IMU interval rule and the
barometer's reference. Pure."""

from __future__ import annotations

import pytest

from services.px4_bridge.samples import BaroConverter, ImuTiming


def test_the_imu_interval_is_the_true_one_across_lost_samples_and_gaps_are_counted():
    t = ImuTiming(nominal_dt_s=0.004, gap_s=0.05)
    assert t.dt_s(1_000_000) == 0.004  # the first sample: nothing before it
    assert t.dt_s(1_004_270) == pytest.approx(0.00427)
    assert t.dt_s(1_104_270) == pytest.approx(0.1) and t.gaps == 1  # never shortened to nominal
    assert t.counters() == {"imu_duplicates": 0, "imu_clock_jumps": 0, "imu_gaps": 1, "imu_bad_times": 0}


def test_a_time_no_px4_clock_shows_is_dropped_and_counted_and_leaves_the_interval_alone():
    # a corrupt (or fuzzed) HIGHRES_IMU with time_usec 2^64 - 1 once made every later time look old
    t = ImuTiming(nominal_dt_s=0.004)
    t.dt_s(5_000_000)
    assert t.dt_s(2 ** 64 - 1) is None and t.dt_s(0) is None and t.dt_s(-5) is None
    assert t.dt_s(5_004_000) == pytest.approx(0.004) and t.clock_jumps == 0
    assert t.counters()["imu_bad_times"] == 3


def test_a_repeated_time_is_dropped_and_a_clock_going_back_restarts_the_interval():
    t = ImuTiming(nominal_dt_s=0.004)
    t.dt_s(5_000_000)
    assert t.dt_s(5_000_000) is None and t.duplicates == 1
    assert t.dt_s(2_000) == 0.004 and t.clock_jumps == 1  # PX4 rebooted
    assert t.dt_s(6_000) == pytest.approx(0.004) and t.gaps == 0  # counted from the new clock


def test_baro_z_is_down_positive_relative_to_the_first_sample():
    b = BaroConverter()
    first = b.convert(10, 489.8, 1)
    assert first.z_ned_m == 0.0 and first.pressure_alt_amsl_m == 489.8
    up = b.convert(20, 494.8, 2)
    assert up.z_ned_m == pytest.approx(-5.0)
    assert b.convert(30, float("nan"), 3) is None and b.rejected == 1


def test_a_recalibrated_barometer_steps_its_reset_counter_and_wraps():
    b = BaroConverter()
    assert b.convert(1, 489.0, 1).reset_counter == 0
    for _ in range(256):
        b.recalibrated()
    assert b.convert(2, 489.1, 2).reset_counter == 0 and b.reset_counter == 0
    b.recalibrated()
    assert b.convert(3, 489.5, 3).reset_counter == 1


def test_a_repeated_height_is_stale_and_dropped_counted():
    b = BaroConverter()
    assert b.convert(1, 489.0, 1) is not None
    assert b.convert(2, 489.0, 2) is None and b.convert(3, 489.0, 3) is None  # stuck, or a stale copy
    assert b.convert(4, float("nan"), 4) is None
    assert b.convert(5, 489.2, 5).z_ned_m == pytest.approx(-0.2)
    assert b.counters() == {"baro_non_finite": 1, "baro_stale_repeats": 2}
