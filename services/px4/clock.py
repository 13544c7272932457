"""PX4's boot clock as a host sees it: the one place for what PX4's time does. Pure: the callers
give the times (``rx_us``, ``wall_us``: host wall clock, µs).

- PX4 stamps its data with its boot clock (µs since it started; HIGHRES_IMU ``time_usec``, uORB
  ``timestamp``). That clock goes back only when PX4 restarts: a time more than
  :data:`REBOOT_JUMP_US` before the previous one means PX4 rebooted (:func:`clock_went_back`).
  A smaller step back is a reordered or repeated sample, which each reader drops as not newer.
- :class:`Px4Clock` maps host wall time to PX4's clock from the samples seen (PX4 time, host
  receive time): the least ``rx - px4`` over the last ``offset_window_us`` (0: the newest sample
  alone; PX4 SITL's clock runs a few percent slow and pauses when PX4 stalls, so a recent pair maps
  best), or MAVLink TIMESYNC once PX4 answered it (:class:`TimesyncEstimator`,
  src/modules/mavlink/mavlink_timesync.cpp). A reboot starts both afresh.

Both bridge links, the estimator and the controller use this rule and this clock.
"""

from __future__ import annotations

import threading
from collections import deque

REBOOT_JUMP_US = 1_000_000
# PX4's boot clock (µs) is far below this (2^53 µs: 285 years, and exact in a float); a time at or
# above it, or not positive, is a corrupt sample's, never a time to map or forward
MAX_PX4_US = 2 ** 53


def plausible_px4_us(t_us: int) -> bool:
    return 0 < t_us < MAX_PX4_US
# a message PX4 sends in the same loop as the newest sample, without a time of its own
# (HIL_STATE_QUATERNION, GPS_RAW_INT on SITL), is at most this much younger than that sample
SAME_LOOP_US = 10_000


def clock_went_back(prev_us: int | None, t_us: int) -> bool:
    """PX4 rebooted between a sample at ``prev_us`` and one at ``t_us`` (its boot clock restarted)."""
    return prev_us is not None and t_us < prev_us - REBOOT_JUMP_US


class TimesyncEstimator:
    """MAVLink TIMESYNC: we send (tc1=0, ts1=host_ns); PX4 answers (tc1=px4_ns, ts1=our ts1).

    The offset host - px4 is taken from the lowest-RTT answer among the last ``window`` answers.
    Answers to requests we did not send (or not among our last ``max_pending`` requests), and
    answers with an RTT above ``max_rtt_ns``, are ignored. Two good answers can disagree about the
    offset by at most about their RTTs; one that disagrees with the current estimate by more than
    ``max_rtt_ns`` means a clock stepped (the host's, under NTP or by hand): the older answers are
    dropped and the estimate restarts from the new one (``steps`` counts this)."""

    def __init__(self, window: int = 10, max_rtt_ns: int = 50_000_000, max_pending: int = 32) -> None:
        self.window = window
        self.max_rtt_ns = max_rtt_ns
        self.max_pending = max_pending
        self.samples: deque[tuple[int, int]] = deque(maxlen=window)  # (rtt, offset)
        self._sent: deque[int] = deque(maxlen=max_pending)
        self.offset_ns: int | None = None
        self.rtt_ns: int | None = None
        self.answered = 0
        self.steps = 0

    def request(self, host_ns: int) -> tuple[int, int]:
        """(tc1, ts1) to send."""
        self._sent.append(host_ns)
        return 0, host_ns

    def on_timesync(self, tc1: int, ts1: int, host_ns: int) -> tuple[int, int] | None:
        """Feed a received TIMESYNC. Returns (tc1, ts1) to answer with when it is PX4's request."""
        if tc1 == 0:
            return host_ns, ts1
        if ts1 not in self._sent:
            return None
        self._sent.remove(ts1)
        rtt = host_ns - ts1
        if rtt < 0 or rtt > self.max_rtt_ns:
            return None
        offset = (ts1 + host_ns) // 2 - tc1
        if self.offset_ns is not None and abs(offset - self.offset_ns) > self.max_rtt_ns:
            self.samples.clear()
            self.steps += 1
        self.samples.append((rtt, offset))
        best = min(self.samples)
        self.rtt_ns, self.offset_ns = best
        self.answered += 1
        return None

    def px4_us(self, host_us: int) -> int | None:
        """PX4 boot time (µs) that corresponds to a host wall-clock time, once synchronised."""
        if self.offset_ns is None:
            return None
        return host_us - self.offset_ns // 1000


class Px4Clock:
    """Host wall clock -> PX4's boot clock, from the PX4 samples seen (and TIMESYNC, if kept).

    :meth:`observe` is called from one thread (the receive path); :meth:`now_us` and
    :meth:`sample_us` may be called from any: the mapping is one attribute, replaced whole."""

    def __init__(self, offset_window_us: int = 0, timesync: bool = False) -> None:
        self.offset_window_us = offset_window_us
        self.reboots = 0
        self.implausible = 0
        self._window: deque[tuple[int, int]] = deque()  # (rx_us, offset_us), offsets increasing
        self._newest: tuple[int, int, int] | None = None  # (px4_us, rx_us, offset_us) as one attribute
        self._lock = threading.Lock()  # TIMESYNC is fed and asked from two threads
        self.timesync: TimesyncEstimator | None = TimesyncEstimator() if timesync else None

    # --- samples --------------------------------------------------------------------------

    def observe(self, px4_us: int, rx_us: int) -> bool:
        """A PX4 sample time seen at host wall time ``rx_us``; True when PX4's clock went back (it
        rebooted: the mapping starts afresh from this sample). An implausible time is ignored
        (:func:`plausible_px4_us`: counted in ``implausible``)."""
        if not plausible_px4_us(px4_us):
            self.implausible += 1
            return False
        newest = self._newest
        rebooted = newest is not None and clock_went_back(newest[0], px4_us)
        if rebooted:
            self.reboots += 1
            self._window.clear()
            self.reset_timesync()
        off = rx_us - px4_us
        w = self._window
        while w and w[-1][1] >= off:  # a monotone deque: the front is the window's least offset
            w.pop()
        w.append((rx_us, off))
        while w[0][0] < rx_us - self.offset_window_us:
            w.popleft()
        self._newest = (px4_us, rx_us, w[0][1])
        return rebooted

    @property
    def offset_us(self) -> int | None:
        """Host wall - PX4 (µs) the samples give; None before the first."""
        newest = self._newest
        return None if newest is None else newest[2]

    @property
    def last_px4_us(self) -> int:
        """The newest sample's PX4 time (0 before the first)."""
        newest = self._newest
        return 0 if newest is None else newest[0]

    def now_us(self, wall_us: int) -> int:
        """PX4's clock at host wall time ``wall_us``: TIMESYNC's once PX4 answered it, else the
        samples' (never before the newest sample); 0 before anything of PX4's time was heard."""
        ts = self.timesync
        if ts is not None:
            est = ts.px4_us(wall_us)
            if est is not None:
                return est
        newest = self._newest
        if newest is None:
            return 0
        return max(newest[0], wall_us - newest[2])

    def sample_us(self, rx_us: int) -> int:
        """PX4's time of a message without one of its own that PX4 sent in the same loop as the
        newest sample: that sample's time plus the little time since it arrived. Not TIMESYNC:
        PX4 SITL's clock runs slow and pauses when PX4 stalls, which a wall-clock mapping cannot follow."""
        newest = self._newest
        if newest is None:
            return self.now_us(rx_us)
        return newest[0] + min(max(rx_us - newest[1], 0), SAME_LOOP_US)

    # --- TIMESYNC (MAVLink) ---------------------------------------------------------------

    def reset_timesync(self) -> None:
        """A new link (reconnected, rebooted): the offset must be measured again."""
        if self.timesync is not None:
            with self._lock:
                self.timesync = TimesyncEstimator()

    def request(self, wall_ns: int) -> tuple[int, int]:
        """A TIMESYNC request to send (tc1, ts1)."""
        assert self.timesync is not None, "a Px4Clock without TIMESYNC"
        with self._lock:
            return self.timesync.request(wall_ns)

    def on_timesync(self, tc1: int, ts1: int, wall_ns: int) -> tuple[int, int] | None:
        """PX4's TIMESYNC: its answer to ours (updates the offset), or its own request (returns
        the reply to send)."""
        if self.timesync is None:
            return None
        with self._lock:
            return self.timesync.on_timesync(tc1, ts1, wall_ns)
