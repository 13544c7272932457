"""Layered configuration for every service: built-in default, then a json5 file, then
environment variables, then CLI flags (each layer overrides the one before).

The built-in default needs no router: each service is a Zenoh peer that listens on its own
loopback port (``port_base + offset``) and connects to the other services' ports, with multicast
scouting and gossip off: the links are exactly the configured ones (a stack on one machine dials
all of itself; another host is dialled only by the hosts that list it). Another host, a router
or client mode are a matter of config (``--connect``, ``--listen``, ``--zenoh-mode`` or a file).

Environment variables (all optional):

=============================  ==========================================================
``FLIGHTSTACK_VEHICLE``        vehicle id, the ``<vehicle>`` in ``uav/<vehicle>/...``
``FLIGHTSTACK_ZENOH_CONFIG``   path of a json5 Zenoh config file (merged over the default)
``FLIGHTSTACK_ZENOH_MODE``     ``peer``, ``client`` or ``router``
``FLIGHTSTACK_ZENOH_CONNECT``  comma-separated endpoints to connect to
``FLIGHTSTACK_ZENOH_LISTEN``   comma-separated endpoints to listen on (empty: none)
``FLIGHTSTACK_ZENOH_PORT_BASE``  first port of the default mesh (default 7450)
``FLIGHTSTACK_ZENOH_MESH_HOST``  address this host's services listen on in the default mesh
                               (default 127.0.0.1)
``FLIGHTSTACK_ZENOH_MESH_PEERS`` comma-separated other hosts to dial (default none): the default
                               mesh spans hosts with these two alone. Dial toward the vehicle:
                               the vehicle lists none (a session that redials a vanished host
                               stalls all its traffic for up to 10 s, zenoh 1.10)
``FLIGHTSTACK_ZENOH_MESH_LINK``  the default mesh's links: ``tcp`` (default; TLS with credentials)
                               or ``quic`` (needs credentials: QUIC is TLS): best-effort streams
                               (the loop's, ``schemas.keys``) go as QUIC datagrams, so a lost
                               packet delays nothing after it (a lossy radio link between hosts)
``FLIGHTSTACK_CREDENTIALS``    folder made by ``flightstack credentials``: authenticate as an
                               identity and enforce the mesh's access control (default: none,
                               an open mesh, warned about at start)
``FLIGHTSTACK_IDENTITY``       identity to run as (default: the service's own on its vehicle,
                               ``controller.1``; tools run as ``operator``)
``FLIGHTSTACK_LOG_LEVEL``      DEBUG, INFO, WARNING, ERROR
``FLIGHTSTACK_LOG_FORMAT``     ``text`` (default) or ``json``
=============================  ==========================================================
"""

from __future__ import annotations

import argparse
import copy
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import json5

from schemas import names
from services.runtime import security
from services.runtime.settings import ConfigError

ENV_PREFIX = "FLIGHTSTACK_"
# the FLIGHTSTACK_<NAME> variables build_config reads (the table above, and FLIGHTSTACK_RT_PRIORITY)
RUNTIME_ENV = ("VEHICLE", "ZENOH_CONFIG", "ZENOH_MODE", "ZENOH_CONNECT", "ZENOH_LISTEN", "ZENOH_PORT_BASE",
               "ZENOH_MESH_HOST", "ZENOH_MESH_PEERS", "ZENOH_MESH_LINK", "CREDENTIALS", "IDENTITY", "LOG_LEVEL",
               "LOG_FORMAT", "RT_PRIORITY")
DEFAULT_PORT_BASE = 7450
# Offsets of each service's listen port in the default loopback mesh (port_base + offset).
MESH_OFFSETS: dict[str, int] = {
    names.SIM: 1,
    names.BRIDGE: 2,
    names.ESTIMATOR: 3,
    names.CONTROLLER: 4,
    names.RECORDER: 5,
    # a spare slot for one more reachable node (a test service, a ground tool); any other
    # name connects to the mesh but listens nowhere unless given --listen
    "aux": 9,
}
# The bridge's router for PX4's Zenoh module (--uorb, flightstack sitl --profile px4-uorb) listens
# on port_base + this: beside the mesh's ports, and not one of them (no service dials it)
UORB_PORT_OFFSET = 6
MODES = ("peer", "client", "router")
# the default mesh's link protocols; QUIC with both reliabilities on one connection: the reliable
# over its streams, the best-effort as datagrams (zenoh's `mixed_rel` endpoint option)
MESH_LINKS = {"tcp": "", "quic": "?mixed_rel=1"}


@dataclass
class RuntimeConfig:
    """What the shared runtime needs to run one service."""

    service: str
    vehicle: str = "1"
    zenoh: dict[str, Any] = field(default_factory=dict)
    log_level: str = "INFO"
    log_format: str = "text"
    health_period_s: float = 1.0
    # the authenticated identity; "" on an open mesh (no credentials)
    identity: str = ""
    credentials: str | None = None
    # SCHED_FIFO priority of the whole process (1..99; 0: the normal scheduler), for the control
    # loop's services: on a loaded machine a woken thread then runs at once (needs CAP_SYS_NICE)
    rt_priority: int = 0

    def zenoh_json(self) -> str:
        return json.dumps(self.zenoh)


def _split_endpoints(value: str | list[str] | None) -> list[str] | None:
    if value is None:
        return None
    items = value if isinstance(value, list) else [value]
    out: list[str] = []
    for item in items:
        out.extend(e.strip() for e in item.split(",") if e.strip())
    for endpoint in out:
        if "/" not in endpoint and endpoint != "none":
            raise ConfigError(f"zenoh endpoint {endpoint!r} needs a protocol, e.g. tcp/{endpoint}")
    return out


def default_zenoh(
    service: str,
    port_base: int = DEFAULT_PORT_BASE,
    mesh_host: str = "127.0.0.1",
    mesh_peers: tuple[str, ...] = (),
    link: str = "tcp",
) -> dict[str, Any]:
    """Peer mesh: listen on our mesh port, connect to every other service's mesh port on this
    host and on each peer host (``link``: one of MESH_LINKS)."""
    own = MESH_OFFSETS.get(service)
    opts = MESH_LINKS[link]
    listen = [f"{link}/{mesh_host}:{port_base + own}{opts}"] if own is not None else []
    connect = [
        f"{link}/{host}:{port_base + off}{opts}"
        for host in (mesh_host, *mesh_peers)
        for name, off in MESH_OFFSETS.items()
        if not (host == mesh_host and name == service)
    ]
    return {
        "mode": "peer",
        "listen": {"endpoints": listen},
        # Never fail at start because a peer or router is not up yet: keep retrying in the
        # background (client mode would otherwise exit at once).
        "connect": {"endpoints": connect, "exit_on_failure": False,
                    "retry": {"period_init_ms": 250, "period_max_ms": 2000, "period_increase_factor": 2}},
        # no gossip: a peer that learnt another host's address by gossip would dial it, and a
        # session that (re)dials a vanished host stalls all its traffic (the vehicle dials no one)
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }


def isolated_router(listen: str, share_with: tuple[str, ...] = ()) -> dict[str, Any]:
    """A router of its own for one device that speaks Zenoh itself (PX4's Zenoh module, a
    zenoh-pico client): it listens on ``listen`` only and scouts nothing, so the device's traffic
    stays off the stack's mesh; it dials ``share_with`` only when asked (e.g. a ROS 2 zenohd that
    should see PX4's topics too)."""
    return {
        "mode": "router",
        "listen": {"endpoints": [listen]},
        "connect": {"endpoints": list(share_with), "exit_on_failure": False},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }


def _deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _set_zenoh_key(zconf: dict[str, Any], item: str) -> None:
    """``KEY:VALUE`` (``--zenoh-cfg``): ``zconf[a][b][c] = json5(VALUE)`` for KEY ``a/b/c``."""
    key, sep, raw = item.partition(":")
    parts = [k for k in key.strip().split("/") if k]
    if not sep or not parts:
        raise ConfigError(f"--zenoh-cfg {item!r}: expected KEY:VALUE, e.g. transport/link/tx/lease:3000")
    try:
        value = json5.loads(raw)
    except ValueError as exc:
        raise ConfigError(f"--zenoh-cfg {item!r}: the value is not json5 ({exc})") from None
    node = zconf
    for k in parts[:-1]:
        child = node.setdefault(k, {})
        if not isinstance(child, dict):
            raise ConfigError(f"--zenoh-cfg {item!r}: {k!r} is not an object in the Zenoh config")
        node = child
    node[parts[-1]] = value


def add_runtime_args(parser: argparse.ArgumentParser) -> None:
    """The flags every service shares (they override file and environment)."""
    g = parser.add_argument_group("runtime (shared by every service)")
    g.add_argument("--vehicle", help="vehicle id in the key prefix uav/<vehicle>/ (default 1)")
    g.add_argument("--zenoh-config", metavar="FILE", help="json5 Zenoh config merged over the default")
    g.add_argument("--zenoh-mode", choices=MODES, help="Zenoh session mode (default peer)")
    g.add_argument(
        "--connect", action="append", metavar="ENDPOINT",
        help="Zenoh endpoint to connect to, e.g. tcp/10.0.0.2:7447 (repeatable, comma-separated)",
    )
    g.add_argument(
        "--listen", action="append", metavar="ENDPOINT",
        help="Zenoh endpoint to listen on (repeatable, comma-separated; 'none' for none)",
    )
    g.add_argument("--port-base", type=int, help="first port of the default mesh (7450)")
    g.add_argument("--mesh-host", help="address our services listen on in the default mesh (127.0.0.1)")
    g.add_argument("--mesh-peer", action="append", metavar="HOST",
                   help="another host to dial (toward the vehicle, which dials none; repeatable, comma-separated)")
    g.add_argument("--mesh-link", choices=tuple(MESH_LINKS),
                   help="the default mesh's links: tcp (TLS with credentials; the default) or quic (needs "
                        "credentials): the loop's best-effort streams as QUIC datagrams, for a lossy link")
    g.add_argument("--credentials", metavar="DIR",
                   help="credentials folder (flightstack credentials DIR): authenticate and enforce access control")
    g.add_argument("--identity", help="identity to run as (default: the service's name; tools: operator)")
    g.add_argument("--zenoh-cfg", action="append", metavar="KEY:VALUE",
                   help="set one Zenoh config key (a /-path) to a json5 value, over everything else, e.g. "
                        "transport/link/tx/lease:3000 (repeatable)")
    g.add_argument("--log-level", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    g.add_argument("--log-format", choices=("text", "json"))
    g.add_argument("--rt-priority", type=int, metavar="N",
                   help="run every thread at SCHED_FIFO priority N (1..99; 0 off, the default; needs CAP_SYS_NICE): "
                        "the control loop's services are not delayed by the rest of a loaded machine")


def build_config(
    service: str,
    args: argparse.Namespace | None = None,
    env: dict[str, str] | None = None,
) -> RuntimeConfig:
    """Resolve the layers into one RuntimeConfig. Raises ConfigError naming the bad setting."""
    env = dict(os.environ if env is None else env)
    a = vars(args) if args is not None else {}

    def pick(flag: str, var: str) -> Any:
        assert var in RUNTIME_ENV, var  # the list that `--env` of flightstack up/sitl checks against
        if a.get(flag) is not None:
            return a[flag]
        return env.get(ENV_PREFIX + var)

    port_base_raw = pick("port_base", "ZENOH_PORT_BASE")
    try:
        port_base = int(port_base_raw) if port_base_raw not in (None, "") else DEFAULT_PORT_BASE
    except ValueError:
        raise ConfigError(f"port base {port_base_raw!r} is not an integer") from None
    if not 1024 <= port_base <= 65000:
        raise ConfigError(f"port base {port_base} must be within 1024..65000")
    mesh_host = pick("mesh_host", "ZENOH_MESH_HOST") or "127.0.0.1"
    peers_raw = pick("mesh_peer", "ZENOH_MESH_PEERS") or []
    peers = [h.strip() for item in ([peers_raw] if isinstance(peers_raw, str) else peers_raw)
             for h in item.split(",") if h.strip()]
    for host in (mesh_host, *peers):
        bracketed_ipv6 = host.startswith("[") and host.endswith("]")
        if "/" in host or (":" in host and not bracketed_ipv6):
            raise ConfigError(f"mesh host {host!r} must be an address or name (IPv6 in brackets), no port")
    link = pick("mesh_link", "ZENOH_MESH_LINK") or "tcp"
    if link not in MESH_LINKS:
        raise ConfigError(f"mesh link {link!r} is not one of {', '.join(MESH_LINKS)}")
    zconf = default_zenoh(service, port_base, mesh_host, tuple(peers), link)
    if link == "quic":  # a slow, lossy link: fewer bytes to lose (msgpack's field names compress well)
        zconf.setdefault("transport", {}).setdefault("unicast", {})["compression"] = {"enabled": True}

    path = pick("zenoh_config", "ZENOH_CONFIG")
    if path:
        p = Path(path)
        if not p.is_file():
            raise ConfigError(f"zenoh config file {p} does not exist")
        try:
            from_file = json5.loads(p.read_text())
        except ValueError as exc:
            raise ConfigError(f"zenoh config file {p} is not valid json5: {exc}") from None
        if not isinstance(from_file, dict):
            raise ConfigError(f"zenoh config file {p} must hold an object")
        zconf = _deep_merge(zconf, from_file)

    mode = pick("zenoh_mode", "ZENOH_MODE")
    if mode:
        if mode not in MODES:
            raise ConfigError(f"zenoh mode {mode!r} is not one of {', '.join(MODES)}")
        zconf["mode"] = mode
    connect = _split_endpoints(pick("connect", "ZENOH_CONNECT"))
    if connect is not None:
        zconf.setdefault("connect", {})["endpoints"] = connect
    listen_raw = pick("listen", "ZENOH_LISTEN")
    if listen_raw is not None:
        listen = _split_endpoints(listen_raw)
        zconf.setdefault("listen", {})["endpoints"] = [e for e in listen if e != "none"]

    for item in a.get("zenoh_cfg") or []:
        _set_zenoh_key(zconf, item)

    vehicle = str(pick("vehicle", "VEHICLE") or "1")
    from schemas.keys import vehicle_prefix

    try:
        vehicle_prefix(vehicle)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    identity, credentials = "", pick("credentials", "CREDENTIALS") or None
    if link == "quic" and not credentials:
        raise ConfigError("mesh link quic needs credentials (QUIC is TLS): --credentials DIR, or --mesh-link tcp")
    if credentials:
        identity = pick("identity", "IDENTITY") or security.identity_for(service, vehicle)
        try:
            tls = security.zenoh_tls(Path(credentials), identity)
            # a client hears everything through its router, so only the router can tell authors
            # apart; it meets every vehicle of the deployment, a peer its own vehicle's services
            mode = zconf.get("mode", "peer")
            vehicles = (security.deployment_vehicles(Path(tls["listen_certificate"]).parent)
                        if mode == "router" else (vehicle,))
        except security.CredentialsError as exc:
            raise ConfigError(str(exc)) from None
        zconf.setdefault("transport", {}).setdefault("link", {})["tls"] = tls
        for part in ("listen", "connect"):
            if part in zconf:
                zconf[part]["endpoints"] = security.tls_endpoints(zconf[part].get("endpoints", []))
        if mode != "client":
            zconf["access_control"] = security.access_control(vehicles)

    level = (pick("log_level", "LOG_LEVEL") or "INFO").upper()
    if level not in ("DEBUG", "INFO", "WARNING", "ERROR"):
        raise ConfigError(f"log level {level!r} is not DEBUG, INFO, WARNING or ERROR")
    fmt = pick("log_format", "LOG_FORMAT") or "text"
    if fmt not in ("text", "json"):
        raise ConfigError(f"log format {fmt!r} is not text or json")
    rt_raw = pick("rt_priority", "RT_PRIORITY")
    try:
        rt_priority = int(rt_raw) if rt_raw not in (None, "") else 0
    except ValueError:
        raise ConfigError(f"real-time priority {rt_raw!r} is not an integer") from None
    if not 0 <= rt_priority <= 99:
        raise ConfigError(f"real-time priority {rt_priority} must be within 0..99 (0: off)")
    return RuntimeConfig(service=service, vehicle=vehicle, zenoh=zconf, log_level=level, log_format=fmt,
                         identity=identity, credentials=credentials, rt_priority=rt_priority)
