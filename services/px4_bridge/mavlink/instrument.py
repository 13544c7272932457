"""Latency instrumentation for bench/bench_bridge.py (``--instrument-latency FILE``): per
instrumented message, kernel datagram arrival (or recv return) -> Zenoh put returned, and per
datagram the receive path's own time. Bound at start: without the flag the receive path has no hook."""

from __future__ import annotations

import json
import time
from pathlib import Path

# the messages whose datagram-to-published latency is recorded
INSTRUMENTED = frozenset({"HIGHRES_IMU", "LOCAL_POSITION_NED", "ATTITUDE_QUATERNION"})


class Instrument:
    """Latency samples: kernel datagram arrival (or recv return) -> Zenoh put returned."""

    def __init__(self, path: Path, cap: int = 400_000) -> None:
        self.path = path
        self.cap = cap
        self.kernel_to_pub_ns: dict[str, list[int]] = {}
        self.recv_to_pub_ns: dict[str, list[int]] = {}
        self.receive_ns: list[int] = []  # per datagram: parse, convert, publish
        self.n = 0

    def record(self, name: str, kernel_ns: int, recv_perf_ns: int) -> None:
        if self.n >= self.cap:
            return
        self.n += 1
        wall = time.time_ns()
        perf = time.perf_counter_ns()
        if kernel_ns:
            self.kernel_to_pub_ns.setdefault(name, []).append(wall - kernel_ns)
        self.recv_to_pub_ns.setdefault(name, []).append(perf - recv_perf_ns)

    def write(self) -> None:
        doc = {"kernel_to_published_ns": self.kernel_to_pub_ns, "recv_to_published_ns": self.recv_to_pub_ns,
               "receive_path_ns": self.receive_ns}
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.path.write_text(json.dumps(doc))
