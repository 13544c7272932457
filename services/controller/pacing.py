"""When the controller sends (pure: no I/O, times come in as arguments).

- :class:`IdleGrid`: idle setpoints (the stream before arming, a ride-through, the thrust cut
  on the ground) go out on a fixed grid of ``period_s``, so their rate is the grid's whatever the
  jitter of the events that ask for one. After a gap longer than a period the grid restarts at
  the asking event: no burst to catch up.
- :class:`ImuGrid`: flight setpoints answer estimates, at most ``max_hz`` by the IMU time of the
  estimates (PX4's attitude controller runs at its IMU integration rate; a faster stream is not
  flown). The control law still runs on every estimate; the unanswered ones are counted.
- :class:`StatusPacer`: the controller's status goes out on change and at least every ``period_s``.
"""

from __future__ import annotations

import math
from collections.abc import Hashable


class IdleGrid:
    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.next_t = -math.inf  # the next slot (our clock, s)

    def due(self, now: float) -> bool:
        """True (and the slot taken) when the next slot has come."""
        period = self.period_s
        if now < self.next_t - 1e-3 * period:  # a thousandth of a period early is on time (float sums)
            return False
        nxt = self.next_t + period
        self.next_t = nxt if nxt > now else now + period
        return True


class ImuGrid:
    def __init__(self, max_hz: float) -> None:
        self.period_us = 1e6 / max_hz
        self.due_us: float | None = None  # IMU time of the next slot
        self.not_answered = 0  # estimates that came faster than max_hz (the law ran, no setpoint)

    def take(self, t_us: int) -> bool:
        """True when the estimate of IMU time ``t_us`` is answered by a setpoint. A slot is taken
        by the first estimate within half a period of it, so an IMU at ``max_hz`` (jitter and all)
        has every estimate answered and a faster one every n-th. One a period or more late (a
        hole) or more than two periods early (PX4's clock went back) restarts the grid at it."""
        period, due = self.period_us, self.due_us
        if due is not None and due - 2 * period <= t_us < due - period / 2:
            self.not_answered += 1
            return False
        self.due_us = due + period if due is not None and abs(t_us - due) < period else t_us + period
        return True


class StatusPacer:
    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.last_t = -math.inf
        self.last_key: Hashable | None = None

    def due(self, now: float, key: Hashable, force: bool = False) -> bool:
        """True (and remembered) when a status saying ``key`` should go out now: forced, changed,
        or the last one is ``period_s`` old."""
        if force or key != self.last_key or now - self.last_t >= self.period_s:
            self.last_key = key
            self.last_t = now
            return True
        return False
