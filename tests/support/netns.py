"""Test hosts in network namespaces: a switch namespace holding a Linux bridge, and one
namespace per host joined to it by a veth pair. Traffic stays inside namespaces the test made.
Needs root and iproute2; ``available()`` says whether this machine can."""

from __future__ import annotations

import os
import shutil
import subprocess
from dataclasses import dataclass, field


def _ip(*args: str, ns: str | None = None) -> None:
    cmd = ["ip", *(["-n", ns] if ns else []), *args]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=20)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)}: {proc.stderr.strip()}")


def available() -> str | None:
    """None when namespaces can be made here, else why not."""
    if os.geteuid() != 0:
        return "needs root"
    if shutil.which("ip") is None:
        return "needs iproute2 (ip)"
    probe = f"fsprobe{os.getpid()}"
    try:
        _ip("netns", "add", probe)
        _ip("netns", "del", probe)
    except RuntimeError as exc:
        return f"ip netns does not work here: {exc}"
    return None


@dataclass
class Hosts:
    """``Hosts(["vehicle", "companion", "ground"])``: each gets address 10.77.<subnet>.<i+1>/24."""

    names: list[str]
    subnet: int = 77
    tag: str = field(default_factory=lambda: f"fs{os.getpid() % 100000}")
    addresses: dict[str, str] = field(default_factory=dict)
    namespaces: dict[str, str] = field(default_factory=dict)

    def __enter__(self) -> Hosts:
        switch = f"{self.tag}-sw"
        try:
            _ip("netns", "add", switch)
            self.namespaces["_switch"] = switch
            _ip("link", "add", "br0", "type", "bridge", ns=switch)
            _ip("link", "set", "br0", "up", ns=switch)
            for i, name in enumerate(self.names):
                ns = f"{self.tag}-{name}"
                _ip("netns", "add", ns)
                self.namespaces[name] = ns
                _ip("link", "set", "lo", "up", ns=ns)
                host_end, switch_end = f"{self.tag}h{i}", f"{self.tag}s{i}"
                _ip("link", "add", host_end, "type", "veth", "peer", "name", switch_end)
                _ip("link", "set", host_end, "netns", ns)
                _ip("link", "set", switch_end, "netns", switch)
                _ip("link", "set", switch_end, "master", "br0", ns=switch)
                _ip("link", "set", switch_end, "up", ns=switch)
                addr = f"10.{self.subnet}.0.{i + 1}"
                _ip("addr", "add", f"{addr}/24", "dev", host_end, ns=ns)
                _ip("link", "set", host_end, "up", ns=ns)
                self.addresses[name] = addr
        except Exception:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        for ns in self.namespaces.values():
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=20)
        self.namespaces.clear()

    def add_address(self, host: str, last_octet: int) -> str:
        """A second address on ``host``'s link (10.77.<subnet>... .<last_octet>), e.g. for a proxy."""
        addr = f"10.{self.subnet}.0.{last_octet}"
        dev = f"{self.tag}h{self.names.index(host)}"
        _ip("addr", "add", f"{addr}/24", "dev", dev, ns=self.namespaces[host])
        return addr

    def prefix(self, host: str) -> list[str]:
        """Command prefix that runs a program on ``host``."""
        return ["ip", "netns", "exec", self.namespaces[host]]


def up_on_hosts(hosts: Hosts, placement: dict[str, list[str]], flight_dir, credentials,
                extra: dict[str, list[str]] | None = None, env: dict[str, dict[str, str]] | None = None) -> dict:
    """``flightstack up --only ...`` on each host of ``placement`` (host -> its services), all in
    one mesh over mutual TLS; ``extra``: more ``up`` arguments per host, ``env``: more (or other)
    environment per host. Links are dialled toward the first host (the vehicle): each host dials
    only the hosts placed before it, so the vehicle dials no one (a Zenoh session that redials a
    vanished host stalls; see the README)."""
    import sys

    from harness.processes import ServiceProcess, stack_env

    procs = {}
    order = list(placement)
    for i, (host, services) in enumerate(placement.items()):
        peers = ",".join(hosts.addresses[h] for h in order[:i])
        host_env = stack_env(7450, "1", **{"FLIGHTSTACK_ZENOH_MESH_HOST": hosts.addresses[host],
                                           "FLIGHTSTACK_ZENOH_MESH_PEERS": peers,
                                           "FLIGHTSTACK_FLIGHT_DIR": str(flight_dir),
                                           "FLIGHTSTACK_CREDENTIALS": str(credentials), **(env or {}).get(host, {})})
        argv = [*hosts.prefix(host), sys.executable, "-m", "services.cli", "up"]
        for s in services:
            argv += ["--only", s]
        procs[host] = ServiceProcess([*argv, *(extra or {}).get(host, [])], host_env, f"up-{host}")
    return procs
