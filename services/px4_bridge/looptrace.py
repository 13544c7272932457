"""The control loop's latency, from the trace every answering setpoint carries (pure: no I/O).

A setpoint that answers an IMU sample carries that sample's receive and publish times and the
estimate's publish time (AttitudeSetpoint.sample_rx_us, sample_pub_us, estimate_pub_us); with its
own ``pub_us`` and the time its datagram left, the bridge has each hop of the loop
(schemas.messages.LOOP_HOPS). ``record`` is on the setpoint path, so it only appends and counts;
the percentiles are computed once per report (1 Hz) on the tick thread: the window's from its
values, the flight's from a 10 µs histogram (numpy, so a report costs tens of µs, not a GIL hold
of milliseconds).
"""

from __future__ import annotations

import numpy as np

from schemas.messages import LOOP_HOPS, AttitudeSetpoint, LatencyStats, LoopLatency

HOPS = tuple(LOOP_HOPS)
BIN_US = 10
MAX_US = 1_000_000  # a hop longer than 1 s lands in the last bin (its exact value still makes max_us)


def _window_stats(values: list[int]) -> LatencyStats:
    if not values:
        return LatencyStats()
    v = sorted(values)
    n = len(v)
    return LatencyStats(n=n, p50_us=v[(n - 1) // 2], p99_us=v[min(n - 1, int(0.99 * n))], max_us=v[-1])


class _Histogram:
    def __init__(self) -> None:
        self.counts = np.zeros(MAX_US // BIN_US + 1, dtype=np.int64)
        self.n = 0
        self.max_us = 0

    def add(self, values: list[int]) -> None:
        if not values:
            return
        a = np.minimum(np.asarray(values, dtype=np.int64) // BIN_US, len(self.counts) - 1)
        np.add.at(self.counts, a, 1)
        self.n += len(values)
        self.max_us = max(self.max_us, max(values))

    def stats(self) -> LatencyStats:
        if self.n == 0:
            return LatencyStats()
        cum = np.cumsum(self.counts)

        last = len(self.counts) - 1

        def q(p: float) -> int:  # the bin's upper edge (the last bin's: the maximum): never below the truth
            i = int(np.searchsorted(cum, max(1, int(np.ceil(p * self.n))), side="left"))
            return min((i + 1) * BIN_US, self.max_us) if i < last else self.max_us

        return LatencyStats(n=self.n, p50_us=q(0.5), p99_us=q(0.99), max_us=self.max_us)


class LoopTrace:
    """Per-hop latency of the setpoints sent: the last window's values and the flight's histograms."""

    def __init__(self) -> None:
        self._window: dict[str, list[int]] = {h: [] for h in HOPS}
        self._flight = {h: _Histogram() for h in HOPS}
        self.traced = 0
        self.untraced = 0
        self.skewed = 0

    def record(self, sp: AttitudeSetpoint, sent_us: int) -> None:
        """One setpoint whose datagram left at ``sent_us`` (host wall clock, µs). Called under the
        forwarder's lock; ``report`` takes the same lock."""
        rx = sp.sample_rx_us
        if rx <= 0:
            self.untraced += 1  # the idle stream, or a controller that does not trace
            return
        self.traced += 1
        w = self._window
        total = sent_us - rx
        if sp.sample_pub_us > 0 and sp.estimate_pub_us > 0:
            hops = (sp.sample_pub_us - rx, sp.estimate_pub_us - sp.sample_pub_us,
                    sp.pub_us - sp.estimate_pub_us, sent_us - sp.pub_us, total)
            for name, v in zip(HOPS, hops, strict=True):
                if v < 0:
                    self.skewed += 1
                    v = 0
                w[name].append(v)
        else:
            w["total"].append(max(0, total))

    def take_window(self) -> tuple[dict[str, list[int]], tuple[int, int, int]]:
        """The window's values (a new window starts) and the counts: O(1), under the forwarder's
        lock; ``report`` then does the work outside it."""
        values, self._window = self._window, {h: [] for h in HOPS}
        return values, (self.traced, self.untraced, self.skewed)

    def report(self, window: tuple[dict[str, list[int]], tuple[int, int, int]], window_s: float) -> LoopLatency:
        """The window taken and the flight so far (one reporting thread: the histograms are its own)."""
        values, (traced, untraced, skewed) = window
        stats = {}
        for name, v in values.items():
            stats[name] = _window_stats(v)
            self._flight[name].add(v)
        return LoopLatency(window_s=window_s, window=stats, flight={h: self._flight[h].stats() for h in HOPS},
                           traced=traced, untraced=untraced, skewed=skewed)


def loop_counters(report: LoopLatency) -> dict[str, float]:
    """The flight's p50 / p99 / max per hop as health counters (``loop_<hop>_p50_us`` ...)."""
    out = {"loop_traced": float(report.traced), "loop_skewed": float(report.skewed)}
    for name, s in report.flight.items():
        out[f"loop_{name}_p50_us"] = float(s.p50_us)
        out[f"loop_{name}_p99_us"] = float(s.p99_us)
        out[f"loop_{name}_max_us"] = float(s.max_us)
    return out
