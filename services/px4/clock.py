"""PX4's boot clock as seen from this host: what the bridge stamps PX4's data with.

Three sources, in order of trust for each use:

- a message's own PX4 time (HIGHRES_IMU ``time_usec``): taken as is, and remembered;
- the newest IMU time plus the little time since it arrived, for messages PX4 sends in the same
  loop without a time of their own (HIL_STATE_QUATERNION, GPS_RAW_INT on SITL). Not the TIMESYNC
  estimate: PX4 SITL's clock runs slow and pauses when PX4 stalls, which a wall-clock
  extrapolation cannot follow;
- the TIMESYNC estimate (offset of PX4's clock from ours, src/modules/mavlink/mavlink_timesync.cpp)
  for event messages (status texts, acks), else the newest IMU time extrapolated.

PX4's clock going back by more than :data:`REBOOT_JUMP_US` means PX4 rebooted (a boot clock only
goes back when it restarts): the TIMESYNC estimate is then started afresh. No I/O: the callers
give the times (``now_s`` monotonic seconds, ``wall_ns`` host wall clock).
"""

from __future__ import annotations

import threading

from services.px4_bridge.mavlink.link import TimesyncEstimator

REBOOT_JUMP_US = 1_000_000
# a sample without its own time is at most this much younger than the newest IMU sample
SAME_LOOP_S = 0.01


class Px4Clock:
    def __init__(self) -> None:
        self._lock = threading.Lock()  # the receive loop and the tick thread share the estimator
        self.timesync = TimesyncEstimator()
        self.reboots = 0
        self._last_us = 0
        self._last_s = 0.0

    def on_sample(self, t_us: int, now_s: float) -> bool:
        """A PX4 sample time (HIGHRES_IMU); True when PX4's clock went back (it rebooted)."""
        rebooted = t_us < self._last_us - REBOOT_JUMP_US
        if rebooted:
            self.reset()
            self.reboots += 1
        self._last_us = t_us
        self._last_s = now_s
        return rebooted

    def reset(self) -> None:
        """A new link (reconnected, rebooted): the offset must be measured again."""
        with self._lock:
            self.timesync = TimesyncEstimator()

    def sample_us(self, now_s: float, wall_ns: int) -> int:
        """PX4's time of a message sent in the same loop as the newest IMU sample."""
        if not self._last_us:
            return self.now_us(now_s, wall_ns)
        return self._last_us + int(min(max(now_s - self._last_s, 0.0), SAME_LOOP_S) * 1e6)

    def now_us(self, now_s: float, wall_ns: int) -> int:
        """PX4's clock now; 0 before anything of PX4's time was heard."""
        est = self.timesync.px4_us(wall_ns // 1000)
        if est is not None:
            return est
        if self._last_us:
            return self._last_us + int((now_s - self._last_s) * 1e6)
        return 0

    def request(self, wall_ns: int) -> tuple[int, int]:
        """A TIMESYNC request to send (tc1, ts1)."""
        with self._lock:
            return self.timesync.request(wall_ns)

    def on_timesync(self, tc1: int, ts1: int, wall_ns: int) -> tuple[int, int] | None:
        """PX4's TIMESYNC: its answer to ours (updates the offset), or its own request (returns
        the reply to send)."""
        with self._lock:
            return self.timesync.on_timesync(tc1, ts1, wall_ns)
