"""The controller's vehicle commands to the bridge, as a channel (pure, no I/O).

- One command in flight at a time, named by a token; an answer to any other token is stale (a
  command we no longer wait for) and changes nothing here.
- An accepted command must still show in PX4's status (the mode, the armed bit) within the
  confirm window, or the attempt failed.
- Failed attempts are retried after a backoff that doubles up to a limit; after ``max_retries``
  the caller gives up (what that means depends on its phase).
- Every arm command stays tracked until answered, whatever the phase does meanwhile: a late
  "accepted" means the vehicle is armed, and the caller must know.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Pending:
    token: int
    command: str
    sent_t: float


@dataclass
class CommandChannel:
    command_timeout_s: float
    answer_grace_s: float  # no answer this long after command_timeout_s: the attempt failed
    backoff_s: float  # the first retry's delay, doubling each retry ...
    backoff_max_s: float  # ... up to this
    max_retries: int
    pending: Pending | None = None
    accepted_t: float | None = None  # the current command accepted at (waiting for the status to show it)
    next_attempt_t: float = -math.inf
    retry: int = 0
    _token: int = 0
    _arm_tokens: set[int] = field(default_factory=set)  # every arm command sent
    _arms_out: dict[int, float] = field(default_factory=dict)  # arm commands not answered yet: token -> sent at

    def send(self, now: float, command: str) -> int:
        """A new command goes out now: its token (the pending one replaced)."""
        self._token += 1
        self.pending = Pending(self._token, command, now)
        if command == "arm":
            self._arm_tokens.add(self._token)
            self._arms_out[self._token] = now
        self.accepted_t = None
        return self._token

    def answered(self, token: int) -> Pending | None:
        """An answer came for ``token``: the pending command it answers (no longer pending), or
        None for an answer to a command we no longer wait for."""
        self._arms_out.pop(token, None)
        p = self.pending
        if p is None or token != p.token:
            return None
        self.pending = None
        return p

    def is_arm(self, token: int) -> bool:
        return token in self._arm_tokens

    def arm_unanswered(self) -> bool:
        return bool(self._arms_out)

    def arm_in_flight(self, now: float, wait_s: float) -> bool:
        """An arm command sent less than ``wait_s`` ago is still unanswered."""
        return any(now - t <= wait_s for t in self._arms_out.values())

    def accepted(self, now: float) -> None:
        self.accepted_t = now

    def drop(self) -> None:
        """Stop waiting for the command in flight (its answer, if any, will be stale)."""
        self.pending = None

    def new_round(self) -> None:
        """A new phase: retries counted afresh, nothing accepted yet, the next attempt due now."""
        self.retry = 0
        self.accepted_t = None
        self.next_attempt_t = -math.inf

    def overdue(self, now: float) -> bool:
        """The command in flight got no answer within the bridge's timeout and the grace."""
        p = self.pending
        return p is not None and now - p.sent_t > self.command_timeout_s + self.answer_grace_s

    def unconfirmed_for_too_long(self, now: float, confirm_timeout_s: float) -> bool:
        return self.accepted_t is not None and now - self.accepted_t > confirm_timeout_s

    def due(self, now: float) -> bool:
        """Nothing in flight, nothing accepted waiting for confirmation, and the backoff over."""
        return self.pending is None and self.accepted_t is None and now >= self.next_attempt_t

    def failed(self, now: float) -> float | None:
        """The attempt failed: the delay before the next one, or None when retries are exhausted."""
        self.accepted_t = None
        self.retry += 1
        if self.retry > self.max_retries:
            return None
        delay = min(self.backoff_max_s, self.backoff_s * 2 ** (self.retry - 1))
        self.next_attempt_t = now + delay
        return delay
