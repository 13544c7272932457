"""``flightstack``: one command line for the whole stack.

Each service is a sub-command (the same as ``python -m services.<name>``); the rest are tools
to bring the stack up, fly it, and look at it.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from schemas import names
from services.runtime import lifeline

# sub-command -> module with ``main(argv) -> int``, and a one-line summary; a service's module is
# services.<name>.app for each of schemas.names.SERVICES
_SUMMARIES = {
    names.SIM: "SITL plant: simulated quadrotor + emulated PX4 on the MAVLink API link",
    names.BRIDGE: "PX4 MAVLink <-> Zenoh keys, with the setpoint safety gate",
    names.ESTIMATOR: "the EKF: IMU + altimeter -> roll, pitch, yaw rate, z, vz",
    names.CONTROLLER: "cascaded altitude control and the offboard sequencer",
    names.RECORDER: "records every key of a vehicle to an MCAP file",
}
SERVICES: dict[str, tuple[str, str]] = {name: (f"services.{name}.app", _SUMMARIES[name]) for name in names.SERVICES}
TOOLS: dict[str, tuple[str, str]] = {
    "up": ("services.cli.up", "start the stack from compose.yaml as local processes"),
    "sitl": ("services.cli.sitl", "fly a full SITL flight locally and write its report (make sitl)"),
    "status": ("services.cli.tools", "show which services are alive and what the vehicle is doing"),
    "cmd": ("services.cli.tools", "send one vehicle command through the bridge (arm, set_mode, ...)"),
    "keys": ("services.cli.tools", "print the Zenoh key table (owners, readers, rates; --markdown)"),
    "schemas": ("services.cli.tools", "write the JSON Schema of every message to a folder"),
    "px4": ("services.cli.px4", "run real PX4 SITL (SIH) in the foreground from your PX4 build (compose.px4.yaml)"),
    "report": ("services.cli.tools", "write summary.json and flight.png of a recorded flight and print its summary"),
    "router": ("services.cli.tools", "run a Zenoh router (Python; no zenohd needed) for client-mode services"),
    "credentials": ("services.cli.tools", "make a deployment's Zenoh credentials (one identity per service)"),
    "plot": ("services.cli.tools", "redraw flight.png from a recording.mcap"),
    "layout": ("services.cli.tools", "write a Foxglove layout (the pilot's plots) for a vehicle's recordings"),
}
ALIASES = {"bridge": "px4_bridge"}


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="flightstack",
        description=(
            "A distributed offboard flight stack for PX4 multirotors. Services talk only over "
            "Zenoh (keys uav/<vehicle>/...); run each on any host. "
            "Use 'flightstack <command> --help' for the options of one command."
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="services:\n"
        + "\n".join(f"  {k:<12} {v[1]}" for k, v in SERVICES.items())
        + "\n\ntools:\n"
        + "\n".join(f"  {k:<12} {v[1]}" for k, v in TOOLS.items())
        + "\n\nexamples:\n  flightstack sitl                 fly take-off, hover, step, land in the sim"
        "\n  flightstack up --profile sim     run the stack from compose.yaml until Ctrl-C"
        "\n  flightstack cmd arm              arm vehicle 1 through the bridge",
    )
    p.add_argument("command", choices=sorted([*SERVICES, *TOOLS, *ALIASES]), metavar="command")
    p.add_argument("args", nargs=argparse.REMAINDER, help="arguments of the command")
    return p


def main(argv: list[str] | None = None) -> int:
    lifeline.hold_to_parent()  # started by a launcher: stop when it dies
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        _parser().print_help()
        return 0
    if argv[0] == "--version":
        from services import __version__

        print(__version__)
        return 0
    ns = _parser().parse_args(argv[:1])
    name = ALIASES.get(ns.command, ns.command)
    module, _ = SERVICES.get(name) or TOOLS[name]
    mod = importlib.import_module(module)
    if name in TOOLS and module == "services.cli.tools":
        return mod.main(name, argv[1:])
    return mod.main(argv[1:])


if __name__ == "__main__":
    sys.exit(main())
