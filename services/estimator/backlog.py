"""How far behind real time a sample is processed, so that a backlog is never published as news.

After the estimator stalls (SIGSTOP, a starved CPU) Zenoh delivers the IMU samples queued
meanwhile in a burst. The filter must take every one of them, but an estimate of a sample from
0.4 s ago is no basis for a setpoint now. Each ImuSample carries ``rx_us``, the bridge host's
wall clock when its datagram arrived; ``now - rx_us`` is the link's latency plus the offset
between the two hosts' clocks. The smallest value seen over a window is that baseline (the
offset drifts slowly, so a window of seconds follows it); a sample arriving much later than the
baseline is backlog. Pure: the caller gives both clocks.
"""

from __future__ import annotations

import math


class BacklogDetector:
    """Windowed minimum of (now - rx) in two half-window buckets: O(1) per sample."""

    def __init__(self, window_s: float = 4.0) -> None:
        if not (math.isfinite(window_s) and window_s > 0):
            raise ValueError(f"window_s must be > 0, got {window_s!r}")
        self.half_us = int(window_s * 1e6 / 2)
        self._bucket_start_us: int | None = None
        self._cur = math.inf
        self._prev = math.inf

    def lag_s(self, now_us: int, rx_us: int) -> float:
        """How much later than the baseline this sample arrives (s, >= 0); 0 without ``rx_us``."""
        if rx_us <= 0:
            return 0.0
        delay = now_us - rx_us
        if self._bucket_start_us is None or now_us - self._bucket_start_us >= self.half_us:
            self._prev = self._cur if self._bucket_start_us is not None else math.inf
            self._cur = math.inf
            self._bucket_start_us = now_us
        self._cur = min(self._cur, delay)
        base = min(self._cur, self._prev)
        return max(0.0, (delay - base) / 1e6)
