"""Test support for flights on real PX4 SITL (SIH): finding PX4, the stack as real processes around
it, dropping its MAVLink stream with nftables, and watching PX4 directly over MAVLink.

PX4 comes only from ``$FLIGHTSTACK_PX4_SITL`` (``.ci/run`` sets it when the machine has one).
Without it the tests that need it are skipped with the reason; with it, a PX4 that cannot start is
a failure, never a skip. Every test uses its own PX4 instance (>= 1; 0 is the user's).
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from harness.processes import ROOT, ServiceProcess, stack_env
from services.px4 import mavlink as mav
from services.px4 import modes
from services.px4 import sitl as px4_sitl

NEEDS_PX4 = f"real PX4 SITL: set {px4_sitl.ENV_VAR} to a PX4 SITL build folder (bin/px4, etc/) or a px4-sitl launcher"


def install() -> px4_sitl.Px4Install:
    """The PX4 SITL to fly, or skip the test saying how to get one."""
    try:
        found = px4_sitl.find_install(None)
    except px4_sitl.Px4SitlError as exc:
        pytest.fail(f"{px4_sitl.ENV_VAR} is set but unusable: {exc}")
    if found is None:
        pytest.skip(NEEDS_PX4)
    return found


def free_instances(n: int, first: int = 1) -> list[int]:
    """``n`` PX4 instances whose ports are free (from ``first`` up; never 0, a user's own PX4)."""
    out: list[int] = []
    i = first
    while len(out) < n:
        i = px4_sitl.pick_instance(first=i)
        out.append(i)
        i += 1
    return out


def sitl(out: Path, port_base: int, *args: str, env: dict | None = None) -> ServiceProcess:
    """``flightstack sitl`` exactly as a user runs it."""
    return ServiceProcess([sys.executable, "-m", "services.cli", "sitl", "--output", str(out), "--port-base",
                           str(port_base), *args], stack_env(port_base, **(env or {})), "sitl")


def up(service: str, port_base: int, instance: int, flight_dir: Path, vehicle: str = "1") -> ServiceProcess:
    """One service of compose.yaml's px4 profile as its own process tree (``flightstack up --only``),
    so that killing it leaves the others running."""
    env = stack_env(port_base, vehicle, FLIGHTSTACK_INSTANCE=str(instance),
                    FLIGHTSTACK_MAVLINK_API_PORT=str(px4_sitl.api_port_remote(instance)),
                    FLIGHTSTACK_FLIGHT_DIR=str(flight_dir))
    return ServiceProcess([sys.executable, "-m", "services.cli", "up", "--profile", "px4", "--only", service],
                          env, f"up-{service}")


def service_pid(launcher: ServiceProcess, service: str, timeout_s: float = 20.0) -> int:
    """The pid of ``service`` started by a ``flightstack up`` process (its child)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for pid in children(launcher.proc.pid):
            try:
                cmd = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if b"services.cli" in cmd and service.encode() in cmd:
                return pid
        time.sleep(0.1)
    raise AssertionError(f"no {service} process under pid {launcher.proc.pid}")


def children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def nft_available() -> str | None:
    """Why nftables cannot be used here (None: it can)."""
    if shutil.which("nft") is None:
        return "nft (nftables) is not installed"
    if os.geteuid() != 0:
        return "nftables needs root"
    return None


@contextlib.contextmanager
def dropped_udp(port: int):
    """Every UDP datagram to 127.0.0.1:``port`` dropped while inside (a hole in PX4's stream to the
    bridge); the table is the test's own and always removed."""
    table = f"flightstack_test_{os.getpid()}_{port}"
    subprocess.run(["nft", "add", "table", "inet", table], check=True)
    try:
        subprocess.run(["nft", "add", "chain", "inet", table, "input",
                        "{ type filter hook input priority 0 ; policy accept ; }"], check=True)
        subprocess.run(["nft", "add", "rule", "inet", table, "input", "udp", "dport", str(port), "drop"],
                       check=True)
        yield
    finally:
        subprocess.run(["nft", "delete", "table", "inet", table], check=False)


class MavlinkWatch:
    """PX4 watched directly on its API link (after the bridge died): binds the bridge's port and
    reads HEARTBEAT (armed, mode) and HIL_STATE_QUATERNION (SIH's truth, requested by the bridge
    before and still streaming), answering with a GCS heartbeat so PX4 keeps sending texts."""

    def __init__(self, instance: int, ground_alt_m: float) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", px4_sitl.api_port_remote(instance)))
        self.sock.settimeout(0.05)
        self.mav = mav.MAVLink(None, 246, mav.MAV_COMP_ID_MISSIONPLANNER)
        self.mav.robust_parsing = True
        self.ground_alt_m = ground_alt_m
        self.armed: bool | None = None
        self.custom_mode = 0
        self.alt_m = math.nan  # above the ground origin
        self.vz_m_s = math.nan  # down positive
        self.max_descent_m_s = 0.0
        self.texts: list[str] = []
        self.modes: list[tuple[float, str]] = []  # (time.monotonic(), nav state name) at each change
        self.timed_texts: list[tuple[float, str]] = []  # (time.monotonic(), STATUSTEXT) as they came
        self._peer = None
        self._hb_t = 0.0

    def poll(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                data, self._peer = self.sock.recvfrom(65535)
            except (TimeoutError, BlockingIOError):
                continue
            if time.monotonic() - self._hb_t > 0.5 and self._peer is not None:
                self._hb_t = time.monotonic()
                hb = mav.mavlink.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3)
                self.sock.sendto(hb.pack(self.mav), self._peer)
            for m in self.mav.parse_buffer(data) or []:
                t = m.get_type()
                if t == "HEARTBEAT" and m.get_srcComponent() == 1 and m.autopilot == mav.MAV_AUTOPILOT_PX4:
                    self.armed = bool(m.base_mode & 0x80)
                    self.custom_mode = m.custom_mode
                    name = modes.nav_state_from_heartbeat(m.base_mode, m.custom_mode)[1]
                    if not self.modes or self.modes[-1][1] != name:
                        self.modes.append((time.monotonic(), name))
                elif t == "HIL_STATE_QUATERNION":
                    self.alt_m = m.alt / 1000.0 - self.ground_alt_m
                    self.vz_m_s = m.vz / 100.0
                    if self.alt_m > 0.05:  # in the air or arriving on the ground
                        self.max_descent_m_s = max(self.max_descent_m_s, self.vz_m_s)
                elif t == "STATUSTEXT":
                    self.texts.append(m.text)
                    self.timed_texts.append((time.monotonic(), m.text))

    def close(self) -> None:
        self.sock.close()


def ulog_and_log_on_failure(proc: px4_sitl.Px4Process | None) -> str:
    return "" if proc is None else f"\nPX4 log tail ({proc.log_path}):\n{proc.log_tail(20)}"


__all__ = ["NEEDS_PX4", "ROOT", "MavlinkWatch", "dropped_udp", "free_instances", "install", "nft_available",
           "service_pid", "sitl", "up"]
