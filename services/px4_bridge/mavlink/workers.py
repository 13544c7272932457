"""The bridge's background threads besides receive and tick, each a small loop around a pure part:

- ``StreamWorker``: asks PX4 for the stream rates when the link comes up (streams.py) and, once
  PX4 SIH sends ground truth, reads SIH's origin;
- ``GcsForwarder``: what a ground station sends, through the GCS filter (gcs.py), to PX4;
- ``TransportWatch``: says why a serial/TCP link cannot be opened (the transport retries by itself).

Each loop counts and logs an unexpected error and goes on: a bug must not stop the bridge.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

from services.px4_bridge.mavlink import streams

LoopError = Callable[[str, BaseException], None]


class StreamWorker:
    def __init__(self, bridge) -> None:
        self.b = bridge
        self._wanted = threading.Event()

    def request(self) -> None:
        """Ask again for every stream (at link up and at every reconnect)."""
        self._wanted.set()

    def run(self) -> None:
        b = self.b
        while not b.svc.stopping:
            if self._wanted.wait(0.25):
                self._wanted.clear()
                self._guard(self._request_streams)
            elif b.truth.origin is None and b.truth.last is not None and b.link.up:
                self._guard(self._fetch_truth_origin)

    def _guard(self, fn: Callable[[], None]) -> None:
        try:
            fn()
        except Exception as exc:
            self.b.loop_error("streams", exc)

    def _fetch_truth_origin(self) -> None:
        b = self.b
        streams.fetch_truth_origin(b.truth, b.run_transaction, b.conf.command_attempts, b.param_types)
        b.log.info("ground truth (HIL_STATE_QUATERNION) origin", extra={"fields": {
            "origin": b.truth.origin, "from": b.truth.origin_source}})

    def _request_streams(self) -> None:
        b = self.b
        r = streams.request_streams(b.conf.streams, b.run_transaction, lambda: not b.svc.stopping and b.link.up)
        for name, why in r.failed:
            b.log.warning("stream rate request for %s failed: %s", name, why)
        b.stats["stream_requests_ok"] += r.accepted
        b.stats["stream_requests_failed"] += len(r.failed)
        b.log.info("stream rates requested", extra={"fields": {
            "accepted": r.accepted, "failed": ",".join(name for name, _ in r.failed)}})


class GcsForwarder:
    def __init__(self, bridge) -> None:
        self.b = bridge

    def run(self) -> None:
        b = self.b
        while not b.svc.stopping:
            try:
                data, _ = b.gcs.recv(0.2)
                for buf in b.gcs_filter.from_gcs(data) if data is not None else ():
                    if b.tx.raw(buf):
                        b.stats["gcs_forwarded_in"] += 1
            except Exception as exc:
                b.loop_error("gcs-forward", exc)
                b.svc.wait(0.01)


class TransportWatch:
    """A serial/TCP link that cannot be opened: warn on each new error and every 30 s, and say so
    in the service state while no heartbeat comes."""

    def __init__(self, transport, endpoint, log, set_state: Callable[[str, str], None]) -> None:
        self.transport, self.endpoint, self.log, self.set_state = transport, endpoint, log, set_state
        self._warned: tuple[str, float] = ("", 0.0)

    def check(self, now: float, link_up: bool) -> None:
        tr = self.transport
        if not tr.is_stream or tr.connected:
            self._warned = ("", 0.0)
            return
        err = getattr(tr, "last_error", "") or "not open yet"
        last_err, last_t = self._warned
        if err != last_err or now - last_t > 30.0:
            self.log.warning("cannot open %s: %s (retrying every %.0f s)", self.endpoint, err, tr.retry_s)
            self._warned = (err, now)
        if not link_up:
            self.set_state("degraded", f"cannot open {self.endpoint}: {err}")


__all__ = ["GcsForwarder", "StreamWorker", "TransportWatch"]
