"""Link bookkeeping: heartbeat liveness, MAVLink sequence gaps, message rates and the TIMESYNC
clock offset. Pure; times come in as arguments (``now`` monotonic seconds, ``*_ns`` wall clock).
"""

from __future__ import annotations

import enum

from services.px4 import mavlink as mav


class Admit(enum.Enum):
    ACCEPT = "accept"  # from our autopilot
    FOUND = "found"  # the first heartbeat of an autopilot: from now on it is ours
    OTHER_SYSTEM = "other_system"  # anything else (a GCS, another vehicle, before discovery)


class AutopilotPin:
    """The one autopilot the bridge talks to: its system id configured, or learnt once from the
    first HEARTBEAT of an autopilot component (not a GCS, not MAV_AUTOPILOT_INVALID); from then
    on everything from another system id is counted and dropped. (Another process on the same
    system id is a different matter: the transport pins the peer address.)"""

    def __init__(self, system: int | None, component: int) -> None:
        self.system = system
        self.component = component

    def admit(self, sysid: int, compid: int, heartbeat: tuple[int, int] | None = None) -> Admit:
        """``heartbeat``: (autopilot, type) when the message is a HEARTBEAT."""
        if self.system is None:
            if (heartbeat is not None and compid == self.component
                    and heartbeat[0] != mav.MAV_AUTOPILOT_INVALID and heartbeat[1] != mav.MAV_TYPE_GCS):
                self.system = sysid
                return Admit.FOUND
            return Admit.OTHER_SYSTEM
        return Admit.ACCEPT if sysid == self.system else Admit.OTHER_SYSTEM


class LinkMonitor:
    """Up from the autopilot's first HEARTBEAT while anything from it (a heartbeat or any other
    message, ``on_message``) is younger than ``timeout_s``: on a lossy link three heartbeats in a
    row can be lost (at 20 % loss, once a couple of minutes) while the 250 Hz IMU stream says the
    autopilot is there all along.

    ``on_heartbeat`` returns "up" on the first heartbeat, "reconnected" on the first one after the
    link was declared lost, else None; ``check`` returns "lost" once when the timeout passes.
    """

    def __init__(self, timeout_s: float = 3.0) -> None:
        self.timeout_s = timeout_s
        self.last_heartbeat: float | None = None
        self.last_message: float | None = None
        self.up = False
        self.ever_up = False
        self.reconnects = 0
        self.losses = 0

    def on_heartbeat(self, now: float) -> str | None:
        self.last_heartbeat = now
        if self.up:
            return None
        self.up = True
        if self.ever_up:
            self.reconnects += 1
            return "reconnected"
        self.ever_up = True
        return "up"

    def on_message(self, now: float) -> None:
        self.last_message = now

    def check(self, now: float) -> str | None:
        heard = max(t for t in (self.last_heartbeat, self.last_message, -float("inf")) if t is not None)
        if self.up and now - heard > self.timeout_s:
            self.up = False
            self.losses += 1
            return "lost"
        return None

    def heartbeat_age(self, now: float) -> float:
        return float("inf") if self.last_heartbeat is None else max(0.0, now - self.last_heartbeat)

    def down_reason(self, now: float) -> str:
        """Why nothing can be sent to the autopilot now ("" while the link is up)."""
        if self.up:
            return ""
        if not self.ever_up:
            return "no PX4 heartbeat received yet"
        return f"no PX4 heartbeat for {self.heartbeat_age(now):.1f} s"


class TickSchedule:
    """What the bridge's 50 Hz tick is due to do at ``now``: our HEARTBEAT (on a fixed grid, never
    a burst after a stall), a TIMESYNC request (only while the link is up), the once-a-second
    rates and counters, and the periodic vehicle status (pushed back by one sent out of turn)."""

    def __init__(self, now: float, heartbeat_period_s: float, timesync_period_s: float,
                 status_rate_hz: float) -> None:
        self.heartbeat_period_s = heartbeat_period_s
        self.timesync_period_s = timesync_period_s
        self.status_period_s = 1.0 / status_rate_hz
        self._next = {"heartbeat": now, "timesync": now, "counters": now, "status": now}

    @staticmethod
    def _on_grid(last_due: float, period_s: float, now: float) -> float:
        """The next slot of a fixed grid; after a stall, one period from now (no catch-up burst)."""
        nxt = last_due + period_s
        return nxt if nxt > now else now + period_s

    def due(self, now: float, link_up: bool) -> list[str]:
        """The jobs due, in the order to run them; each is rescheduled."""
        nxt = self._next
        out = []
        if now >= nxt["heartbeat"]:
            nxt["heartbeat"] = self._on_grid(nxt["heartbeat"], self.heartbeat_period_s, now)
            out.append("heartbeat")
        if self.timesync_period_s > 0 and link_up and now >= nxt["timesync"]:
            nxt["timesync"] = now + self.timesync_period_s
            out.append("timesync")
        if now >= nxt["counters"]:
            nxt["counters"] = now + 1.0
            out.append("counters")
        if now >= nxt["status"]:
            nxt["status"] = self._on_grid(nxt["status"], self.status_period_s, now)
            out.append("status")
        return out

    def status_sent(self, now: float) -> None:
        """A status went out of turn (the link was lost): the next periodic one a period later."""
        self._next["status"] = now + self.status_period_s


class RateMeter:
    """Per-name message rates from cumulative counts sampled now and then."""

    def __init__(self) -> None:
        self.counts: dict[str, int] = {}
        self._prev: dict[str, int] = {}
        self._prev_t: float | None = None
        self.rates_hz: dict[str, float] = {}

    def count(self, name: str) -> None:
        self.counts[name] = self.counts.get(name, 0) + 1

    def sample(self, now: float) -> dict[str, float]:
        counts = dict(self.counts)
        if self._prev_t is not None and now > self._prev_t:
            dt = now - self._prev_t
            self.rates_hz = {k: round((v - self._prev.get(k, 0)) / dt, 2) for k, v in counts.items()
                             if v != self._prev.get(k, 0) or k in self.rates_hz}
        self._prev, self._prev_t = counts, now
        return self.rates_hz
