"""What both links (MAVLink and uORB) do alike to PX4's samples before they are published. Pure.

- :class:`ImuTiming`: the one rule for an IMU sample's interval. ``accel_dt_s`` = ``gyro_dt_s`` =
  the time from the previous published sample to this one on PX4's clock, the true interval this
  sample stands for, also when samples were lost in between: a gap is never shortened to the
  nominal interval, the consumer decides (the estimator flags an IMU dt above its ``max_dt_s``).
  Gaps above ``gap_s`` are counted. The first sample, and one older than the last (PX4's clock
  went back: it rebooted, ``clock_jumps``; a link to PX4 does not reorder its IMU stream), has no
  previous sample: it gets the nominal dt and the interval restarts from it. A repeated time is
  not a new sample (``duplicates``): dropped.
- :class:`BaroConverter`: the barometric altitude as z down-positive from the first sample, with
  a reset counter that steps when PX4 recalibrates the barometer.
"""

from __future__ import annotations

import math

from schemas.messages import BaroAltitude
from services.px4.clock import plausible_px4_us

NOMINAL_IMU_DT_S = 0.004  # PX4's 250 Hz IMU stream
IMU_GAP_S = 0.05  # longer than the estimator's max_dt_s: counted as a gap


class ImuTiming:
    def __init__(self, nominal_dt_s: float = NOMINAL_IMU_DT_S, gap_s: float = IMU_GAP_S) -> None:
        self.nominal_dt_s = nominal_dt_s
        self.gap_s = gap_s
        self.last_t_us: int | None = None
        self.duplicates = 0
        self.clock_jumps = 0
        self.gaps = 0
        self.bad_times = 0

    def dt_s(self, t_us: int) -> float | None:
        """The interval sample ``t_us`` stands for (s), or None when it is not a new sample, or its
        time is not one PX4's clock can show (dropped, counted)."""
        if not plausible_px4_us(t_us):
            self.bad_times += 1
            return None
        last = self.last_t_us
        if last is None:
            dt = self.nominal_dt_s
        elif t_us == last:
            self.duplicates += 1
            return None
        elif t_us < last:
            self.clock_jumps += 1  # PX4 rebooted: the interval restarts from this sample
            dt = self.nominal_dt_s
        else:
            dt = (t_us - last) * 1e-6
            if dt > self.gap_s:
                self.gaps += 1
        self.last_t_us = t_us
        return dt

    def counters(self) -> dict[str, int]:
        return {"imu_duplicates": self.duplicates, "imu_clock_jumps": self.clock_jumps, "imu_gaps": self.gaps,
                "imu_bad_times": self.bad_times}


class BaroConverter:
    """Barometric altitude (AMSL, m) -> BaroAltitude with z_ned_m down-positive relative to the
    first accepted sample. Non-finite altitudes are dropped (counted), and so is a height equal to
    the previous one: a barometer's noise (PX4 SIH: 1 Pa, ~8 cm) never repeats a float exactly, so
    a repeat is a stuck sensor or a stale copy (MAVLink ALTITUDE keeps sending PX4's last air data
    once its barometer stopped), never a new height. Seen on PX4 SIH: its barometer simulation
    died after arming and a frozen height pinned the estimate to the ground while the vehicle
    climbed; dropped, the estimator sees its altimeter lost and the controller lands.

    :meth:`recalibrated` marks a step of the barometer's own origin (PX4 changed its offset
    calibration): the following samples carry a new ``reset_counter``, so that a consumer
    re-references instead of taking the step for a change of height."""

    def __init__(self) -> None:
        self.ref_alt_m: float | None = None
        self.rejected = 0
        self.stale_repeats = 0
        self.reset_counter = 0
        self._last_alt_m = math.nan

    def counters(self) -> dict[str, int]:
        return {"baro_non_finite": self.rejected, "baro_stale_repeats": self.stale_repeats}

    def recalibrated(self) -> None:
        self.reset_counter = (self.reset_counter + 1) & 0xFF

    def convert(self, t_us: int, alt_amsl_m: float, rx_us: int) -> BaroAltitude | None:
        if not math.isfinite(alt_amsl_m):
            self.rejected += 1
            return None
        if alt_amsl_m == self._last_alt_m:
            self.stale_repeats += 1
            return None
        self._last_alt_m = alt_amsl_m
        if self.ref_alt_m is None:
            self.ref_alt_m = alt_amsl_m
        return BaroAltitude(t_us=t_us, rx_us=rx_us, pressure_alt_amsl_m=alt_amsl_m,
                            z_ned_m=-(alt_amsl_m - self.ref_alt_m), reset_counter=self.reset_counter)
