"""What the bridge did with our setpoints, from its vehicle status (pure, no I/O).

The bridge reports, per setpoint source, how many it forwarded and refused and why
(``VehicleStatus.setpoint_sources``, ``setpoint_holder``). The controller compares that with what
it sent:

- before asking for OFFBOARD, :meth:`SetpointWatch.unconfirmed` says why not yet ("" once our idle
  stream is forwarded and the vehicle is held by us);
- in flight, :meth:`SetpointWatch.problem` says why our setpoints are not reaching the vehicle
  over the last ``window_s``: most of them refused (stale or from the future: the hosts' clocks;
  another source holding the vehicle), most never heard (the mesh does not let this identity
  publish setpoints), or more counted under our name than we sent: someone else speaks as us (on
  an open mesh a source's name is the sender's word; on a secured one only the controller's
  identity may publish setpoints at all). "" when they are fine, or with a bridge that does not
  report sources. The sequencer answers a problem in flight with FAILSAFE: PX4 lands.
"""

from __future__ import annotations

import math
from collections import deque

from schemas.messages import SetpointSourceStats, VehicleStatus

CONFIRM_GRACE_S = 1.0  # a status or two on its way after the stream starts
FRESH_S = 0.5  # our source counts as live in the status while its last setpoint is this young
IMPERSONATION_MARGIN = 10  # setpoints under our name beyond what we sent, before we call it another sender


def _clock_hint(why: str, stats: SetpointSourceStats | None) -> str:
    if why in ("stale", "future") and stats is not None and math.isfinite(stats.arrival_age_ms):
        return why + (f": they arrive {stats.arrival_age_ms:.0f} ms old by the bridge's clock (a clock offset "
                      "between the hosts?)")
    return why


class SetpointWatch:
    def __init__(self, source: str, window_s: float) -> None:
        self.source = source
        self.window_s = window_s
        self.mine: SetpointSourceStats | None = None  # our line in the newest status
        self._books: deque[tuple[float, int, int, int]] = deque(maxlen=256)  # (t, sent, forwarded, refused)
        # problem() is asked on every estimate (250 Hz) but changes only with a status: its answer is
        # kept until the next status (or forget()) and asked again only for another status object
        self._answer: tuple[VehicleStatus | None, str] | None = None

    def on_status(self, now: float, status: VehicleStatus, sent: int) -> None:
        """A vehicle status; ``sent``: setpoints we have published so far."""
        if status.setpoint_sources is None:
            return
        self.mine = next((x for x in status.setpoint_sources if x.source == self.source), None)
        fwd, rej = (self.mine.forwarded, self.mine.rejected) if self.mine is not None else (0, 0)
        self._books.append((now, sent, fwd, rej))
        self._answer = None

    def forget(self) -> None:
        """Judge afresh (after our own stall: setpoints queued before it may arrive late)."""
        self._books.clear()
        self._answer = None

    def problem(self, status: VehicleStatus | None) -> str:
        if self._answer is None or self._answer[0] is not status:
            self._answer = (status, self._judge(status))
        return self._answer[1]

    def _judge(self, status: VehicleStatus | None) -> str:
        books = self._books
        if len(books) < 2 or status is None or status.setpoint_sources is None:
            return ""
        t1, sent1, fwd1, rej1 = books[-1]
        # each setpoint we send is forwarded or refused once at most, and the bridge's counts for our
        # source started with us: more under our name, ever, than we sent is another sender speaking
        # as us (an open mesh lets anyone name any source). Totals, not the window: a status delayed
        # by the link cannot make them look more than we sent.
        if fwd1 + rej1 > sent1 + IMPERSONATION_MARGIN:
            return (f"someone else sends setpoints as {self.source!r}: the bridge counted {fwd1 + rej1} under our "
                    f"name ({fwd1} forwarded), we sent {sent1}")
        # the newest book at least window_s older than the last (books are in time order)
        old = next((b for b in reversed(books) if t1 - b[0] >= self.window_s), None)
        if old is None:
            return ""
        t0, sent0, fwd0, rej0 = old
        sent, fwd, rej = sent1 - sent0, fwd1 - fwd0, rej1 - rej0
        span = f"{t1 - t0:.1f} s"
        if rej >= 5 and rej > fwd:
            why = self.mine.last_rejection if self.mine is not None else "?"
            if why == "other_source":
                why = f"other_source: the vehicle is held by {status.setpoint_holder or '(unnamed)'}"
            why = _clock_hint(why, self.mine)
            return f"the bridge refused {rej} of our setpoints in {span}, forwarded {fwd} (last: {why})"
        if sent >= 10 and fwd + rej <= 0.25 * sent:
            return (f"the bridge heard {fwd + rej} of our {sent} setpoints in {span} (may this identity publish "
                    "setpoints on the mesh?)")
        return ""

    def unconfirmed(self, now: float, status: VehicleStatus | None, streaming_for_s: float, stream_s: float) -> str:
        if status is None or status.setpoint_sources is None:
            return ""
        mine = self.mine
        if (mine is not None and mine.forwarded > 0 and mine.last_rx_age_s < FRESH_S
                and status.setpoint_holder == self.source):
            return ""
        if streaming_for_s < stream_s + CONFIRM_GRACE_S:
            return "streaming; waiting for the bridge's status to show our setpoints forwarded"
        if mine is None:
            return (f"streaming, but the bridge has heard none of our setpoints (source {self.source!r}; may this "
                    "identity publish setpoints on the mesh?)")
        if status.setpoint_holder and status.setpoint_holder != self.source:
            return f"streaming, but the vehicle is held by another setpoint source: {status.setpoint_holder}"
        why = _clock_hint(mine.last_rejection or "not yet forwarded", mine)
        return f"streaming, but the bridge refuses our setpoints ({mine.rejected} refused; last: {why})"
