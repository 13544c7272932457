"""Structured logs: one line per record with UTC time, level, service and message.

Extra fields go in ``extra={"fields": {...}}`` and come out as ``key=value`` (text) or as JSON
keys (``FLIGHTSTACK_LOG_FORMAT=json``).
"""

from __future__ import annotations

import json
import logging
import sys
import time

# a record is one line: control characters in a message (a PX4 status text is whatever bytes PX4
# or a corrupt frame sent) come out escaped, so that no text can forge a line of another record
_CONTROL = {c: f"\\x{c:02x}" for c in (*range(0x20), 0x7F)} | {0x0A: "\\n", 0x0D: "\\r", 0x09: "\\t"}


def one_line(text: str) -> str:
    """``text`` with its control characters escaped (``\\n``, ``\\x1b``, ...)."""
    return text.translate(_CONTROL)


class _Formatter(logging.Formatter):
    def __init__(self, service: str, as_json: bool) -> None:
        super().__init__()
        self.service = service
        self.as_json = as_json

    def format(self, record: logging.LogRecord) -> str:
        ts = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created))
        ts += f".{int(record.msecs):03d}Z"
        fields = getattr(record, "fields", None) or {}
        msg = one_line(record.getMessage())
        if record.exc_info:
            msg += "\n" + self.formatException(record.exc_info)
        if self.as_json:
            doc = {"ts": ts, "level": record.levelname, "service": self.service, "msg": msg}
            doc.update({k: v for k, v in fields.items() if k not in doc})
            return json.dumps(doc, default=str)
        kv = " ".join(f"{k}={one_line(str(v))}" for k, v in fields.items())
        return f"{ts} {record.levelname:<7} {self.service}: {msg}" + (f" {kv}" if kv else "")


def setup_logging(service: str, level: str = "INFO", fmt: str = "text") -> logging.Logger:
    """Configure the root logger once for this process; return the service's logger."""
    root = logging.getLogger()
    for h in list(root.handlers):
        root.removeHandler(h)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_Formatter(service, fmt == "json"))
    root.addHandler(handler)
    root.setLevel(level)
    return logging.getLogger(service)


class RateLimitedLog:
    """Log the first ``burst`` occurrences of a kind of event, then every ``every``-th."""

    def __init__(self, logger: logging.Logger, burst: int = 5, every: int = 100) -> None:
        self.logger = logger
        self.burst = burst
        self.every = every
        self.counts: dict[object, int] = {}

    def warning(self, kind: object, msg: str, *args: object) -> None:
        self._log(logging.WARNING, kind, msg, args, False)

    def error(self, kind: object, msg: str, *args: object) -> None:
        """An unexpected error, with the traceback of the exception being handled."""
        self._log(logging.ERROR, kind, msg, args, True)

    def _log(self, level: int, kind: object, msg: str, args: tuple, exc_info: bool) -> None:
        n = self.counts.get(kind, 0) + 1
        self.counts[kind] = n
        if n <= self.burst or n % self.every == 0:
            self.logger.log(level, msg + " (occurrence %d)", *args, n, exc_info=exc_info)
