"""The bridge's command scheduler: vehicle commands run to PX4's final answer, at most one per
command id at a time, within their caller's timeout.

No MAVLink I/O here: what to send goes to the ``transmit`` callback, and what arrives from the
autopilot (acks, heartbeats, status texts, parameter values) is fed in with :meth:`feed`. The
transaction logic itself (retries, the two acks of DO_SET_MODE, confirmation in the heartbeat) is
``commands.Transaction``; this module adds the concurrency rules:

- one transaction per command id (or parameter name): a second waits for the first, but only
  within its own timeout; one that cannot start in time is answered BUSY and never sent;
- a transaction that starts late gets only the time left, so nothing reaches the vehicle after
  its caller gave up;
- at shutdown, running transactions are told to finish and waited for (bounded).
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Callable

from services.px4_bridge import commands
from services.runtime import mono_s


class CommandScheduler:
    def __init__(self, transmit: Callable[[commands.Send], None], stopping: Callable[[], bool],
                 clock: Callable[[], float] = mono_s) -> None:
        self._transmit = transmit
        self._stopping = stopping
        self._clock = clock
        self._cond = threading.Condition()
        self._active: set[commands.Transaction] = set()
        self._locks: dict[object, threading.Lock] = {}
        self._locks_lock = threading.Lock()
        self._holders: dict[object, str] = {}  # lock key -> what runs under it (for "busy")

    @property
    def busy(self) -> bool:
        """A transaction is running (a cheap check before :meth:`feed`)."""
        return bool(self._active)

    def feed(self, fn: Callable[[commands.Transaction], commands.Send | None]) -> None:
        """Give what arrived to every running transaction (``fn(tx)``) and send what they answer."""
        out = []
        with self._cond:
            for tx in self._active:
                s = fn(tx)
                if s is not None:
                    out.append(s)
            self._cond.notify_all()
        for s in out:
            self._transmit(s)

    def run(self, spec: commands.CommandSpec, t_start: float | None = None) -> commands.Outcome:
        """Run one command to its final answer. The whole thing, waiting for another command with
        the same id included, fits in ``spec.timeout_s`` counted from ``t_start`` (default now)."""
        clock = self._clock
        t0 = clock() if t_start is None else t_start
        key = spec.command if spec.kind == "command_long" else ("param", spec.param_name)
        with self._locks_lock:
            lock = self._locks.setdefault(key, threading.Lock())
        t_wait = clock()
        if not lock.acquire(timeout=max(0.0, spec.timeout_s - (t_wait - t0))):
            return self._busy(spec, key, clock() - t0)
        try:
            waited = clock() - t_wait
            left = spec.timeout_s - (clock() - t0)
            if left < commands.MIN_TIMEOUT_S:
                return self._busy(spec, key, clock() - t0)
            self._holders[key] = spec.what
            if left < spec.timeout_s:
                spec = dataclasses.replace(spec, timeout_s=left)
            out = self._run_locked(spec)
            if waited >= 0.05:
                out.message += f" (it first waited {waited:.1f} s for another command with the same id)"
            return out
        finally:
            self._holders.pop(key, None)
            lock.release()

    def drain(self, timeout_s: float) -> int:
        """Wake every running transaction and wait (at most ``timeout_s``) for them to end; the
        number still running."""
        with self._cond:
            self._cond.notify_all()
            self._cond.wait_for(lambda: not self._active, timeout=max(0.0, timeout_s))
            return len(self._active)

    def _busy(self, spec: commands.CommandSpec, key: object, waited_s: float) -> commands.Outcome:
        other = self._holders.get(key, "another command")
        return commands.Outcome(ok=False, result_name="BUSY", elapsed_s=round(waited_s, 4),
                                message=f"busy: another command is in progress ({other}); {spec.what} not sent "
                                        f"(waited {waited_s:.1f} s of its {spec.timeout_s:g} s timeout)")

    def _run_locked(self, spec: commands.CommandSpec) -> commands.Outcome:
        tx = commands.Transaction(spec, self._clock())
        with self._cond:
            out = tx.start(self._clock())
            self._active.add(tx)
        try:
            while True:
                if out is not None:
                    self._transmit(out)
                with self._cond:
                    if tx.done:
                        break
                    out = tx.poll(self._clock())
                    if tx.done:
                        break
                    if out is None:
                        self._cond.wait(0.02)
                if self._stopping():
                    return commands.Outcome(ok=False, message=f"{spec.what}: the bridge is stopping",
                                            attempts=tx.attempts)
        finally:
            with self._cond:
                self._active.discard(tx)
                self._cond.notify_all()
        return tx.outcome
