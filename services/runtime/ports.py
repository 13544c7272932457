"""Who holds a port: a stack already running on this machine's mesh is named before a flight
waits for ever beside it (``flightstack sitl``, ``flightstack up``)."""

from __future__ import annotations

import os
import socket
from pathlib import Path

from services.runtime.config import DEFAULT_PORT_BASE, MESH_OFFSETS

_TCP_LISTEN = "0A"


def taken(port: int, udp: bool = False, host: str = "127.0.0.1") -> bool:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM if udp else socket.SOCK_STREAM)
    try:
        if not udp:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # a closed link's TIME_WAIT is no holder
        s.bind((host, port))
    except OSError:
        return True
    finally:
        s.close()
    return False


def _inodes(port: int, udp: bool) -> set[str]:
    found: set[str] = set()
    for table in (("udp", "udp6") if udp else ("tcp", "tcp6")):
        try:
            lines = Path(f"/proc/net/{table}").read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            if len(f) > 9 and int(f[1].rsplit(":", 1)[1], 16) == port and (udp or f[3] == _TCP_LISTEN):
                found.add(f[9])
    return found


def holder(port: int, udp: bool = False) -> str:
    """'pid N (its command line)' of the process bound to ``port`` on this host, '' when unknown
    (another user's process, or not Linux)."""
    inodes = {f"socket:[{i}]" for i in _inodes(port, udp)}
    if not inodes:
        return ""
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            for fd in (proc / "fd").iterdir():
                if os.readlink(fd) in inodes:
                    cmd = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
                    return f"pid {proc.name} ({cmd[:120]})"
        except OSError:
            continue
    return ""


def mesh_conflict(port_base: int | None, services: list[str], udp_ports: dict[str, int] | None = None) -> str:
    """Why the default loopback mesh (``port_base`` + each service's offset) and these UDP ports
    cannot be taken now ('' when they can): the first one held, and by whom."""
    base = port_base or DEFAULT_PORT_BASE
    wanted = [(f"TCP {base + MESH_OFFSETS[n]} ({n}'s mesh port)", base + MESH_OFFSETS[n], False)
              for n in services if n in MESH_OFFSETS]
    wanted += [(f"UDP {port} ({what})", port, True) for what, port in (udp_ports or {}).items()]
    for what, port, udp in wanted:
        if taken(port, udp):
            who = holder(port, udp)
            return (f"{what} is held{' by ' + who if who else ''}: another stack runs on this machine; stop it"
                    f"{' (kill ' + who.split()[1] + ')' if who else ''}, or fly beside it on other ports "
                    "(--port-base N / FLIGHTSTACK_ZENOH_PORT_BASE, --instance N)")
    return ""
