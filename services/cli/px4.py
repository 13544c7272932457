"""``flightstack px4``: real PX4 SITL (SIH) in the foreground, from a PX4 SITL build you have.

The autopilot of a container deployment on real PX4 (``compose.px4.yaml`` runs it in the sim's
place, sharing the bridge's network namespace): it boots a fresh PX4 on ``--instance`` with the
flights' parameters (services/px4/sitl.py ``FLIGHT_PARAMS``) and any ``--param``, streams PX4's
console to stdout, and stops PX4 on SIGTERM / SIGINT (exit 0) or exits 1 when PX4 dies.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time

from services.px4 import sitl as px4_sitl


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="flightstack px4",
        description="Run real PX4 SITL (SIH quadrotor) in the foreground until SIGTERM: a fresh boot on --instance "
        "(MAVLink API link: PX4 binds 14580+N and sends to 14540+N on 127.0.0.1), PX4's console on stdout.")
    p.add_argument("--px4-sitl", metavar="PATH",
                   help=f"a PX4 SITL build folder (bin/px4, etc/) or a px4-sitl launcher (default: {px4_sitl.ENV_VAR})")
    p.add_argument("--instance", type=int, default=0, help="PX4 SITL instance N (default 0: alone in its namespace)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="a PX4 parameter set at boot, e.g. SIH_MASS=1.4 (repeatable)")
    p.add_argument("--boot-timeout", type=float, default=60.0, help="seconds PX4 may take to boot (default 60)")
    return p


def _params(pairs: list[str]) -> dict[str, float]:
    out: dict[str, float] = {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        try:
            if not sep or not name.isupper():
                raise ValueError
            out[name] = float(value)
        except ValueError:
            raise px4_sitl.Px4SitlError(f"--param {pair!r} is not NAME=VALUE (a PX4 parameter and a number)") from None
    return out


def _follow(path, stop: threading.Event, out) -> None:
    """PX4's console (its log file) to ``out`` as it grows."""
    offset = 0
    while not stop.wait(0.2):
        try:
            with open(path, "rb") as f:
                f.seek(offset)
                chunk = f.read()
        except OSError:
            continue
        offset += len(chunk)
        if chunk:
            out.write(chunk.decode(errors="replace"))
            out.flush()


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        params = _params(args.param)
        install = px4_sitl.find_install(args.px4_sitl)
        if install is None:
            raise px4_sitl.Px4SitlError(f"no PX4 SITL given: pass --px4-sitl PATH or set {px4_sitl.ENV_VAR} (a PX4 "
                                        "SITL build folder with bin/px4 and etc/, or a px4-sitl launcher)")
    except px4_sitl.Px4SitlError as exc:
        print(f"flightstack px4: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    try:
        print(f"px4: starting PX4 SITL instance {args.instance} from {install}", flush=True)
        # the bridge may be listening on the API link's port already: it waits for this PX4
        proc = px4_sitl.start(install, args.instance, wait_s=args.boot_timeout,
                              params={**px4_sitl.FLIGHT_PARAMS, **params}, bridge_listening=True)
    except px4_sitl.Px4SitlError as exc:
        print(f"flightstack px4: {exc}", file=sys.stderr)
        return 2
    with proc:
        if install.kind == "launcher":  # a launcher boots PX4 stock: the parameters are set live
            for name, value in params.items():
                px4_sitl.set_param(proc, name, value)
        print(f"px4: PX4 SITL instance {args.instance} up in {proc.boot_s:.1f} s (pid {proc.pid}); API link "
              f"{px4_sitl.api_port_px4(args.instance)} -> {px4_sitl.api_port_remote(args.instance)}", flush=True)
        follower = threading.Thread(target=_follow, args=(proc.log_path, stop, sys.stdout), daemon=True)
        follower.start()
        while not stop.wait(0.5):
            if not proc.alive():
                print(f"flightstack px4: PX4 exited; its last lines:\n{proc.log_tail()}", file=sys.stderr)
                return 1
        print("px4: stopping PX4", flush=True)
    time.sleep(0.3)  # the follower's last lines
    return 0


if __name__ == "__main__":
    sys.exit(main())
