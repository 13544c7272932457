"""Setpoints from Zenoh to the vehicle: decoded, through the safety gate, sent by a sender.

No sockets and no Zenoh here: the shell hands in each payload and a sender for its link to PX4:
``MavlinkSetpoints`` (mavlink/setpoints.py) packs SET_ATTITUDE_TARGET / SET_POSITION_TARGET_LOCAL_NED with the shell's
encoder (``send_packed``, under its transmit lock), the uORB one (uorb/outbound.py) makes PX4's
own offboard topics. Checking and sending are one step under one lock, so two sources'
setpoints cannot interleave between the gate's verdict and the send.

Each setpoint is sent at most once (gate.py refuses duplicates and stale ones); a refused one is
counted by reason (the gate's counts, in the vehicle status) and logged rate-limited. Each attitude
setpoint sent goes into the loop's trace (looptrace.py) with the time its datagram left.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from schemas.codec import DecodeError, decode
from schemas.messages import AttitudeSetpoint, LoopLatency, PositionSetpoint, SeqGaps, SetpointSourceStats
from services.px4_bridge.gate import AttitudeCommand, PositionCommand, SetpointGate
from services.px4_bridge.looptrace import LoopTrace


@dataclass(frozen=True)
class GateSnapshot:
    """The gate's counts at one moment (for the status and the health counters)."""

    forwarded: int
    rejections: dict[str, int]
    sources: list[SetpointSourceStats]
    holder: str
    clock_resets: int
    handovers: int


class SetpointSender(Protocol):
    """Sends one checked setpoint to PX4; False when it could not be sent."""

    def attitude(self, cmd: AttitudeCommand) -> bool: ...

    def position(self, cmd: PositionCommand) -> bool: ...


class SetpointForwarder:
    def __init__(self, gate: SetpointGate, sender: SetpointSender, link_ok: Callable[[], bool],
                 now_us: Callable[[], int], on_malformed: Callable[[str, str], None],
                 on_rejected: Callable[[str, str, str, str], None]) -> None:
        self.gate = gate
        self.sender = sender
        self._link_ok = link_ok
        self._now_us = now_us
        self._on_malformed = on_malformed  # (key, why): the runtime's per-key rejection count and log
        self._on_rejected = on_rejected  # (kind, source, reason, detail): a rate-limited log line
        self._lock = threading.Lock()
        self.send_errors = 0
        self.seq = SeqGaps(max_streams=64)  # setpoints lost between a source and us (bounded, as the gate's sources)
        self.loop = LoopTrace()

    @property
    def seq_gaps(self) -> int:
        return self.seq.gaps

    def _checked(self, key: str, payload: bytes, schema: type, check, kind: str):
        """Decode and gate one setpoint (``_lock`` held): the command to send, or None."""
        try:
            sp = decode(schema, payload)
        except DecodeError as exc:
            self.gate.reject("malformed")
            self._on_malformed(key, str(exc))
            return None
        track = (kind, str(sp.source))
        self.seq.update(sp.seq, track)
        v = check(sp, self._now_us(), link_up=self._link_ok())
        if not v.ok:
            self._on_rejected(kind, str(sp.source)[:80] or "(unnamed)", v.reason, v.detail)
            return None
        return sp, v.command

    def attitude(self, key: str, payload: bytes) -> None:
        """One AttitudeSetpoint payload: sent (and traced), or a counted refusal."""
        with self._lock:
            checked = self._checked(key, payload, AttitudeSetpoint, self.gate.check_attitude, "attitude")
            if checked is None:
                return
            sp, command = checked
            if self.sender.attitude(command):
                self.loop.record(sp, self._now_us())
            else:
                self.send_errors += 1

    def position(self, key: str, payload: bytes) -> None:
        """One PositionSetpoint payload: sent, or a counted refusal."""
        with self._lock:
            checked = self._checked(key, payload, PositionSetpoint, self.gate.check_position, "position")
            if checked is not None and not self.sender.position(checked[1]):
                self.send_errors += 1

    def loop_report(self, window_s: float) -> LoopLatency:
        """The loop's latency since the last report and over the flight (one caller: the tick):
        the window is taken under the lock, the percentiles computed off it."""
        with self._lock:
            window = self.loop.take_window()
        return self.loop.report(window, window_s)

    def snapshot(self) -> GateSnapshot:
        with self._lock:  # the gate's dicts grow on Zenoh's callback threads
            g = self.gate
            return GateSnapshot(g.forwarded, dict(g.rejections), g.source_stats(self._now_us()), g.holder or "",
                                g.clock_resets, g.handovers)
