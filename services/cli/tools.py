"""Small tools of the ``flightstack`` CLI: keys, schemas, status, cmd, router, credentials, plot."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from schemas import keys, names
from schemas.jsonschema import write_all
from schemas.messages import VehicleCommandRequest
from services.px4.modes import SET_MODE_NAMES
from services.runtime import ConfigError, QueryError, Service, add_runtime_args, build_config, security


def _keys_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="flightstack keys",
                                description="Print the Zenoh key table: each key's schema, owners (the only "
                                "identities allowed to publish or answer on it), readers and rate (Hz).")
    p.add_argument("--vehicle", default="<vehicle>", help="vehicle id to fill in (default: a placeholder)")
    p.add_argument("--markdown", action="store_true", help="as the README's markdown table")
    return p


def _keys(argv: list[str]) -> int:
    p = _keys_parser()
    args = p.parse_args(argv)
    try:
        if args.vehicle != "<vehicle>":
            keys.vehicle_prefix(args.vehicle)  # a key segment: no '/', '*' or spaces
        print(keys.markdown_table(args.vehicle) if args.markdown else keys.text_table(args.vehicle))
    except ValueError as exc:
        p.error(str(exc))
    return 0


def _schemas_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="flightstack schemas",
                                description="Write the JSON Schema of every message to a folder (strict JSON; "
                                "units in the field names: _m, _m_s, _rad, _us, ...).")
    p.add_argument("folder", type=Path, nargs="?", default=Path("out/schemas"),
                   help="folder to write <Message>.json into (default out/schemas)")
    return p


def _schemas(argv: list[str]) -> int:
    args = _schemas_parser().parse_args(argv)
    for path in write_all(args.folder):
        print(path)
    return 0


def _session_parser(prog: str, description: str, extra) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description=description)
    extra(p)
    add_runtime_args(p)
    return p


def _session(prog: str, argv: list[str], description: str, extra) -> tuple[argparse.Namespace, Service]:
    args = _session_parser(prog, description, extra).parse_args(argv)
    if args.log_level is None:
        args.log_level = "WARNING"
    return args, Service(prog.replace(" ", "-"), build_config(prog.replace(" ", "-"), args),
                         install_signal_handlers=False)


# the services a liveliness token can name (flightstack status --wait-alive)
KNOWN_SERVICES = names.SERVICES
STATUS_DESCRIPTION = "Show which services are alive and what the vehicle is doing."


def _status_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--wait-alive", action="append", metavar="SERVICE",
                   help=f"exit 0 once these services are alive, 1 on timeout (a healthcheck); "
                   f"one of {', '.join(KNOWN_SERVICES)} (repeatable)")
    p.add_argument("--timeout", type=float, default=5.0, metavar="S", help="seconds to wait (default 5)")


def _status(argv: list[str]) -> int:
    try:
        args, svc = _session("flightstack status", argv, STATUS_DESCRIPTION, _status_args)
        unknown = set(args.wait_alive or []) - set(KNOWN_SERVICES)
        if unknown:  # a typo would otherwise wait out the timeout and report it "not alive"
            raise ConfigError(f"--wait-alive: unknown service {', '.join(sorted(unknown))}; the services are "
                              f"{', '.join(KNOWN_SERVICES)}")
    except ConfigError as exc:
        print(f"flightstack status: {exc}", file=sys.stderr)
        return 2
    with svc:
        deadline = time.monotonic() + args.timeout
        if args.wait_alive:
            want = set(args.wait_alive)
            while time.monotonic() < deadline:
                if want <= svc.alive_services():
                    return 0
                time.sleep(0.2)
            print(f"not alive after {args.timeout:.0f} s: {', '.join(sorted(want - svc.alive_services()))}",
                  file=sys.stderr)
            return 1
        latest: dict[str, object] = {}
        health: dict[str, object] = {}
        svc.subscribe(keys.SERVICE_STATUS, lambda m: health.__setitem__(m.service, m))
        svc.subscribe(keys.VEHICLE_STATUS, lambda m: latest.__setitem__("vehicle", m))
        svc.subscribe(keys.CONTROLLER_STATUS, lambda m: latest.__setitem__("controller", m))
        time.sleep(min(args.timeout, 1.5))
        alive = sorted(svc.alive_services())
        print(f"vehicle {svc.vehicle}: alive services: {', '.join(alive) if alive else 'none'}")
        me = svc.config.identity
        print(f"  mesh: {'authenticated as ' + me if me else 'OPEN (no credentials)'}")
        for name in alive:
            h = health.get(name)
            if h is not None:
                print(f"  {name}: {h.state} identity={h.identity or 'none (open mesh)'}"
                      + (f" rejected={sum(h.rejected.values())}" if h.rejected else ""))
        v = latest.get("vehicle")
        if v is not None:
            print(f"  vehicle: link_up={v.link_up} armed={v.armed} mode={v.nav_state_name} "
                  f"landed={v.landed_state_name} failsafe={v.failsafe}")
            if v.setpoint_rejections:
                print("  setpoints refused by the bridge: "
                      + ", ".join(f"{k}={n}" for k, n in sorted(v.setpoint_rejections.items())))
            for src in v.setpoint_sources or []:
                held = " (holds the vehicle)" if src.source == v.setpoint_holder else ""
                print(f"  setpoint source {src.source}{held}: forwarded={src.forwarded} rejected={src.rejected}"
                      + (f" last_rejection={src.last_rejection}" if src.last_rejection else "")
                      + f" arrival_age={src.arrival_age_ms:.1f} ms heard {src.last_rx_age_s:.1f} s ago")
        c = latest.get("controller")
        if c is not None:
            print(f"  controller: phase={c.phase} reason={c.reason!r}")
    return 0


CMD_DESCRIPTION = "Send one vehicle command through the bridge."


def _cmd_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("command", choices=names.COMMANDS)
    p.add_argument("value", nargs="*", help=f"mode name for set_mode ({', '.join(SET_MODE_NAMES)}); "
                   "NAME [VALUE] for params (VALUE in the parameter's own unit)")
    p.add_argument("--force", action="store_true", help="force arm/disarm (PX4's 21196)")
    p.add_argument("--in-air", action="store_true",
                   help="allow a forced disarm while PX4 is not landed (the vehicle falls); operator only")
    p.add_argument("--timeout", type=float, default=5.0, metavar="S",
                   help="seconds to wait for PX4's verdict (default 5)")


def _cmd(argv: list[str]) -> int:
    try:
        args, svc = _session("flightstack cmd", argv, CMD_DESCRIPTION, _cmd_args)
    except ConfigError as exc:
        print(f"flightstack cmd: {exc}", file=sys.stderr)
        return 2
    req = VehicleCommandRequest(command=args.command, force=args.force, in_air=args.in_air, timeout_s=args.timeout,
                                requester=f"flightstack cmd (pid {os.getpid()})")
    if args.command == "set_mode":
        if len(args.value) != 1 or args.value[0].upper() not in SET_MODE_NAMES:
            print(f"flightstack cmd: set_mode needs one mode name, one of {', '.join(SET_MODE_NAMES)}",
                  file=sys.stderr)
            return 2
        req.mode = args.value[0].upper()
    elif args.command in ("get_param", "set_param"):
        if not args.value:
            print(f"flightstack cmd: {args.command} needs a parameter name", file=sys.stderr)
            return 2
        req.param_name = args.value[0]
        if args.command == "set_param":
            try:
                req.param_value = float(args.value[1])
            except (IndexError, ValueError):
                print("flightstack cmd: set_param needs NAME VALUE (a number)", file=sys.stderr)
                return 2
    with svc:
        try:
            res = svc.query(keys.OPERATOR_COMMAND, req, timeout_s=args.timeout + 2.0)
        except QueryError as exc:
            print(f"no answer from the bridge: {exc}", file=sys.stderr)
            return 1
    print(f"{'OK' if res.ok else 'FAILED'}: {res.message or res.result_name}")
    for t in res.status_texts:
        print(f"  PX4: {t}")
    if res.param_value is not None:
        print(f"  value: {res.param_value}")
    return 0 if res.ok else 1


def _router_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="flightstack router",
        description="Run a Zenoh router (a Python session in mode 'router'). Services then join it with "
        "--zenoh-mode client --connect tcp/<router>:7447 --listen none, or as peers with a listen endpoint "
        "of their own (peers behind a router need one to reach each other).",
    )
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="endpoint to listen on (repeatable; default tcp/0.0.0.0:7447)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT", help="another router to connect to")
    p.add_argument("--credentials", metavar="DIR",
                   help="the deployment's credentials: mutual TLS, and the router enforces the access control "
                   "(default: FLIGHTSTACK_CREDENTIALS, else an open router)")
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    return p


def _router(argv: list[str]) -> int:
    """A Zenoh router in Python (no zenohd binary exists on PyPI or in Debian)."""
    args = _router_parser().parse_args(argv)
    credentials = args.credentials or os.environ.get("FLIGHTSTACK_CREDENTIALS", "")
    env = {"FLIGHTSTACK_CREDENTIALS": credentials, "FLIGHTSTACK_ZENOH_MODE": "router",
           "FLIGHTSTACK_ZENOH_LISTEN": ",".join(args.listen or ["tcp/0.0.0.0:7447"]),
           "FLIGHTSTACK_ZENOH_CONNECT": ",".join(args.connect or []), "FLIGHTSTACK_LOG_LEVEL": args.log_level}
    try:
        conf = build_config("router", env=env)
    except ConfigError as exc:
        print(f"flightstack router: {exc}", file=sys.stderr)
        return 2
    with Service("router", conf) as svc:
        svc.run_forever()
    return 0


def _credentials_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="flightstack credentials",
        description="Make a deployment's Zenoh credentials: a certificate authority and one certificate per "
        f"identity, for mutual TLS on every mesh link: each vehicle's services ({', '.join(security.VEHICLE_ROLES)}; "
        "named with the vehicle, e.g. controller.1: they may use uav/<that vehicle>/** alone) and the deployment's "
        f"{', '.join(security.DEPLOYMENT_ROLES)} (every vehicle). Each identity gets a folder DIR/<identity>/ with "
        "ca.pem and its own .pem/.key, all a host or container of it needs (compose.yaml mounts "
        "DIR/<service>.<vehicle>); ca.key stays in DIR, on this machine. Give a whole folder to local services with "
        "--credentials DIR or FLIGHTSTACK_CREDENTIALS.")
    p.add_argument("folder", type=Path, help="folder to create (readable by you only)")
    p.add_argument("--vehicle", action="append", metavar="ID",
                   help="a vehicle of the deployment (repeatable, comma-separated; default 1). Given an existing "
                        "deployment, adds the vehicles it does not have, signed by its CA (restart the router)")
    p.add_argument("--uid", metavar="UID[:GID]",
                   help="give each container identity's folder and key (the services', the router's) to this "
                        "user, readable by it alone: the containers' user (compose.yaml runs them as FLIGHTSTACK_UID, "
                        "default 10001); needs root unless it is you")
    p.add_argument("--overwrite", action="store_true", help="replace existing credentials (every node must restart)")
    p.add_argument("--print-acl", action="store_true",
                   help="print the access-control policy (json) of the deployment in DIR: what its Zenoh router "
                        "enforces (flightstack router --credentials DIR builds the same)")
    return p


def _owner(text: str | None) -> tuple[int, int] | None:
    if text is None:
        return None
    uid, _, gid = text.partition(":")
    if not uid.isdigit() or (gid and not gid.isdigit()):
        raise security.CredentialsError(f"--uid {text!r} is not UID or UID:GID (numbers, e.g. 10001 or 10001:10001)")
    return int(uid), int(gid or uid)


def _credentials(argv: list[str]) -> int:
    args = _credentials_parser().parse_args(argv)
    vehicles = [v.strip() for item in (args.vehicle or ["1"]) for v in item.split(",") if v.strip()]
    try:
        if args.print_acl:
            print(json.dumps(security.access_control(security.deployment_vehicles(args.folder)), indent=2))
            return 0
        owner = _owner(args.uid)
        adding = (args.folder / security.CA_CERT).exists() and not args.overwrite
        security.create(args.folder, vehicles=vehicles, overwrite=args.overwrite, owner=owner)
        have = security.deployment_vehicles(args.folder)
    except (security.CredentialsError, OSError) as exc:
        print(f"flightstack credentials: {exc}", file=sys.stderr)
        return 2
    made = security.identities(vehicles if adding else have)
    if adding:
        made = tuple(n for n in made if security.vehicle_of(n) is not None)
    print(f"credentials for {', '.join(made)} in {args.folder}"
          + (f" (the containers' for uid {owner[0]}, gid {owner[1]})" if owner else ""))
    print(f"the deployment's vehicles: {', '.join(have)}" + ("; restart its router (its policy names them)"
                                                            if adding else ""))
    print(f"use: export FLIGHTSTACK_CREDENTIALS={args.folder.resolve()}")
    return 0


def _plot_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="flightstack plot",
                                description="Redraw a flight's plot (altitude m, vertical speed m/s, thrust 0..1, the "
                                "loop's latency ms, PX4 mode and phase; time in s) from any recording.mcap.")
    p.add_argument("recording", type=Path, help="a recording.mcap (flightstack sitl, flightstack recorder)")
    p.add_argument("--output", type=Path, help="the PNG to write (default: flight.png beside the recording)")
    p.add_argument("--vehicle", default="1", help="vehicle id whose keys to plot (default 1)")
    return p


def _plot(argv: list[str]) -> int:
    args = _plot_parser().parse_args(argv)
    from mcap.exceptions import McapError

    from services.cli.sitl.plot import plot_flight
    from services.cli.sitl.report import load_flight

    if not args.recording.is_file():
        print(f"flightstack plot: {args.recording} does not exist", file=sys.stderr)
        return 2
    out = args.output or args.recording.with_name("flight.png")
    try:
        flight, _counts, _source = load_flight(args.recording, args.vehicle)
        plot_flight(flight, out, title=f"{args.recording} (vehicle {args.vehicle})")
    except (ValueError, McapError) as exc:  # nothing of that vehicle in it, or not an MCAP file
        print(f"flightstack plot: {args.recording}: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    print(out)
    return 0


def _report_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="flightstack report",
        description="Judge a recorded flight as flightstack sitl does (on the simulator's ground truth, else PX4 "
        "SIH's): write summary.json and flight.png beside its recording.mcap and print the summary. Exit code 0 "
        "only if the flight met its checks. For flights the launcher did not run (docker compose).")
    p.add_argument("flight", type=Path, help="a flight folder holding recording.mcap (e.g. flights/latest)")
    p.add_argument("--vehicle", default="1", help="vehicle id (default 1)")
    p.add_argument("--controller-exit-code", type=int, metavar="CODE",
                   help="the controller's exit code, when known (docker compose up --exit-code-from controller)")
    return p


def _report(argv: list[str]) -> int:
    args = _report_parser().parse_args(argv)
    from mcap.exceptions import McapError

    from services.cli.sitl import report
    from services.cli.sitl.analysis import Goals

    folder = args.flight.parent if args.flight.name == "recording.mcap" else args.flight
    if not (folder / "recording.mcap").is_file():
        print(f"flightstack report: {folder / 'recording.mcap'} does not exist", file=sys.stderr)
        return 2
    try:
        summary = report.write_report(folder, args.vehicle, args.controller_exit_code, Goals(), stack_code=None)
    except (ValueError, McapError, OSError) as exc:
        print(f"flightstack report: {folder / 'recording.mcap'}: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    report.print_summary(summary, sys.stdout)
    print(f"report: {folder / 'summary.json'}  plot: {summary['plot']}")
    return 0 if summary["passed"] else 1


def _layout_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="flightstack layout",
        description="Write a Foxglove layout for a vehicle's recordings: altitude (m, up), vertical speed (m/s), "
        "thrust (0..1), roll and pitch (deg), PX4 mode and controller phase, the loop's latency (us), on the "
        "recording's named fields. In Foxglove: open recording.mcap, then Layouts -> Import from file.")
    p.add_argument("--vehicle", default="1", help="vehicle id whose keys the plots read (default 1)")
    p.add_argument("--output", type=Path, help="the JSON file to write (default: print it)")
    return p


def _layout(argv: list[str]) -> int:
    p = _layout_parser()
    args = p.parse_args(argv)
    from services.recorder import foxglove

    try:
        text = json.dumps(foxglove.layout(args.vehicle), indent=2) + "\n"
    except ValueError as exc:
        p.error(str(exc))
    if args.output is None:
        sys.stdout.write(text)
        return 0
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(text)
    print(args.output)
    return 0


# tool -> (its argument parser, its main): the parsers are also read by tests (every option's unit)
TOOLS = {
    "keys": (_keys_parser, _keys),
    "schemas": (_schemas_parser, _schemas),
    "status": (lambda: _session_parser("flightstack status", STATUS_DESCRIPTION, _status_args), _status),
    "cmd": (lambda: _session_parser("flightstack cmd", CMD_DESCRIPTION, _cmd_args), _cmd),
    "router": (_router_parser, _router),
    "credentials": (_credentials_parser, _credentials),
    "plot": (_plot_parser, _plot),
    "report": (_report_parser, _report),
    "layout": (_layout_parser, _layout),
}


def build_parser(tool: str) -> argparse.ArgumentParser:
    return TOOLS[tool][0]()


def main(tool: str, argv: list[str]) -> int:
    return TOOLS[tool][1](argv)
