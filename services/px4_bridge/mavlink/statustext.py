"""Joining PX4's STATUSTEXT chunks. Pure; time comes in as ``now`` (seconds, monotonic).

How PX4 sends them (src/modules/mavlink/streams/STATUSTEXT.hpp): every text gets a fresh ``id``
(a counter that starts at 0, so ``id`` 0 is a real id, not "single chunk"), the text is cut into
50-character chunks with ``chunk_seq`` 0, 1, ..., all sent back to back. A chunk shorter than 50
characters is the last one; a text whose length is a multiple of 50 ends on a full chunk with no
terminator. So a full chunk is held until the next chunk of the same text, a different text from
the same sender, or ``hold_s`` passes — then the text is complete. Missing chunks are marked
with "[...]".
"""

from __future__ import annotations

from dataclasses import dataclass, field

CHUNK_LEN = 50


@dataclass
class JoinedText:
    severity: int
    text: str
    chunks: int
    incomplete: bool = False


@dataclass
class _Pending:
    id: int
    severity: int
    parts: list[str] = field(default_factory=list)
    next_seq: int = 0
    gaps: bool = False
    since: float = 0.0


class StatusTextJoiner:
    def __init__(self, hold_s: float = 0.3, max_chunks: int = 32) -> None:
        self.hold_s = hold_s
        self.max_chunks = max_chunks
        self._pending: dict[tuple[int, int], _Pending] = {}

    @property
    def pending(self) -> int:
        """Texts waiting for more chunks (``poll`` finishes them after ``hold_s``)."""
        return len(self._pending)

    def add(self, source: tuple[int, int], severity: int, text: str, text_id: int, chunk_seq: int,
            now: float) -> list[JoinedText]:
        """Feed one STATUSTEXT; returns the texts completed by it (0, 1 or 2)."""
        out: list[JoinedText] = []
        text = text.split("\x00", 1)[0]
        p = self._pending.get(source)
        if p is not None and (p.id != text_id or chunk_seq < p.next_seq):
            out.append(self._finish(source))
            p = None
        if p is None:
            p = _Pending(text_id, severity, since=now)
            self._pending[source] = p
        if chunk_seq > p.next_seq:
            p.gaps = True
            p.parts.append("[...]")
        p.parts.append(text)
        p.next_seq = chunk_seq + 1
        p.severity = min(p.severity, severity)
        p.since = now
        if len(text) < CHUNK_LEN or len(p.parts) >= self.max_chunks:
            out.append(self._finish(source))
        return out

    def poll(self, now: float) -> list[JoinedText]:
        """Texts whose last (full) chunk has waited ``hold_s`` with nothing following."""
        done = [s for s, p in self._pending.items() if now - p.since >= self.hold_s]
        return [self._finish(s) for s in done]

    def _finish(self, source: tuple[int, int]) -> JoinedText:
        p = self._pending.pop(source)
        return JoinedText(p.severity, "".join(p.parts), chunks=len([x for x in p.parts if x != "[...]"]),
                          incomplete=p.gaps)
