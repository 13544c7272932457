"""Test support: real service processes on hermetic ports, and a real Zenoh test client.

Nothing here mocks Zenoh, MAVLink or a service: ``ServiceProcess`` runs ``python -m ...`` in a
subprocess; ``client()`` opens a real Zenoh session on the test's own loopback mesh.
"""

from __future__ import annotations

import os
import random
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

from services.runtime import Service, build_config, lifeline

ROOT = Path(__file__).resolve().parents[1]


def _port_free(port: int, kind: int) -> bool:
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _ephemeral_low() -> int:
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


def free_port_base() -> int:
    """A base whose next 10 TCP ports are free (the loopback mesh uses base+1..base+9), below the
    kernel's ephemeral range: outgoing connections (Zenoh's own) never take a port we will listen on."""
    rng = random.Random(os.getpid() ^ time.monotonic_ns())
    top = max(12000, _ephemeral_low() - 20)
    for _ in range(200):
        base = rng.randrange(10000, top, 10)
        if all(_port_free(base + i, socket.SOCK_STREAM) for i in range(10)):
            return base
    raise RuntimeError("no free port range")


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stack_env(port_base: int, vehicle: str = "1", **extra: str) -> dict[str, str]:
    env = dict(os.environ)
    env.update(
        FLIGHTSTACK_ZENOH_PORT_BASE=str(port_base),
        FLIGHTSTACK_VEHICLE=vehicle,
        PYTHONUNBUFFERED="1",
        PYTHONPATH=str(ROOT) + os.pathsep + env.get("PYTHONPATH", ""),
    )
    for k in ("FLIGHTSTACK_ZENOH_CONNECT", "FLIGHTSTACK_ZENOH_LISTEN", "FLIGHTSTACK_ZENOH_MODE",
              "FLIGHTSTACK_ZENOH_CONFIG"):
        env.pop(k, None)
    env.update(extra)
    return env


class ServiceProcess:
    """One real process; its combined output goes to a temp file (read with ``output()``)."""

    def __init__(self, args: list[str], env: dict[str, str], name: str = "") -> None:
        self.name = name or args[0]
        self._log = tempfile.NamedTemporaryFile(prefix=f"{self.name}-", suffix=".log", delete=False)
        self.proc = subprocess.Popen(
            args, env=lifeline.child_env(env), cwd=ROOT, stdout=self._log, stderr=subprocess.STDOUT,
            start_new_session=True,
        )

    @classmethod
    def module(cls, module: str, *args: str, env: dict[str, str]) -> ServiceProcess:
        return cls([sys.executable, "-m", module, *args], env, name=module.rsplit(".", 1)[-1])

    def output(self) -> str:
        return Path(self._log.name).read_text(errors="replace")

    def alive(self) -> bool:
        return self.proc.poll() is None

    def signal(self, sig: int) -> None:
        if self.alive():
            self.proc.send_signal(sig)

    def stop(self, timeout_s: float = 10.0) -> int:
        """SIGTERM, wait; SIGKILL if it hangs. Returns the exit code."""
        if self.alive():
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        return self.proc.returncode

    def kill(self) -> None:
        if self.alive():
            self.proc.kill()
            self.proc.wait(5)

    def __enter__(self) -> ServiceProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def client(port_base: int, vehicle: str = "1", name: str = "tester") -> Service:
    """A real Zenoh session joined to the test's mesh (listen nowhere, connect to all)."""
    env = stack_env(port_base, vehicle, FLIGHTSTACK_LOG_LEVEL="WARNING")
    return Service(name, build_config(name, env=env), install_signal_handlers=False)


def wait_until(pred: Callable[[], object], timeout_s: float, what: str, period_s: float = 0.05) -> object:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(period_s)
    raise AssertionError(f"timed out after {timeout_s:.1f} s waiting for {what}")


class Collector:
    """Thread-safe list of received messages, for subscriptions in tests."""

    def __init__(self) -> None:
        self.items: list = []
        self._lock = threading.Lock()

    def __call__(self, msg: object) -> None:
        with self._lock:
            self.items.append(msg)

    def snapshot(self) -> list:
        with self._lock:
            return list(self.items)

    def __len__(self) -> int:
        with self._lock:
            return len(self.items)
