"""``flightstack sitl`` (``make sitl``): fly one full SITL flight and report on it.

Starts sim, bridge, estimator, controller and recorder from ``compose.yaml`` as local
processes, shows live progress, and when the controller has flown its mission (take-off, hover,
step, land) stops the stack and writes, under one folder per flight:

- ``summary.json``  the flight's numbers and checks (report.py, judged by analysis.py), versions used;
- ``flight.png``    altitude, vertical speed, thrust and the mode / phase timeline;
- ``recording.mcap`` every key of the vehicle (open it in Foxglove);
- ``stack.log``     every service's log, prefixed with its name.

Exit code 0 only if the flight met its checks.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import sys
import threading
import time
from pathlib import Path

from schemas import keys
from schemas.names import CONTROLLER
from services.cli import up as launcher
from services.cli.sitl import report
from services.cli.sitl.analysis import Goals
from services.cli.sitl.progress import Progress, Tee
from services.controller.mission import MissionError, load_mission, parse_wind_flag, resolve_mission
from services.px4 import sitl as px4_sitl
from services.px4_bridge.uorb.inbound import EXTRA_PUBLISHERS as UORB_EXTRA_PUBLISHERS
from services.runtime import ConfigError, Service, build_config, ports, security
from services.runtime.config import DEFAULT_PORT_BASE, UORB_PORT_OFFSET
from services.sim.params import SimParams


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="flightstack sitl",
        description="Fly a full SITL flight with the whole stack as local processes (from compose.yaml), "
        "then write summary.json, flight.png, recording.mcap and stack.log to one folder per flight. "
        "Exit code 0 only if the flight met its checks.",
    )
    p.add_argument("--output", type=Path, help="flight folder (default flights/<UTC time>)")
    p.add_argument("--compose", type=Path, default=launcher.DEFAULT_COMPOSE)
    p.add_argument("--profile", action="append", default=None,
                   help="compose profile: sim (the project's plant, default), px4 (real PX4 SITL over MAVLink) or "
                        "px4-uorb (real PX4 SITL over its Zenoh module: uORB topics; needs --px4-sitl)")
    p.add_argument("--px4-sitl", metavar="PATH", default=None,
                   help=f"real PX4 SITL to start for this flight (implies --profile px4): a PX4 SITL build folder "
                        f"(bin/px4, etc/) or a px4-sitl launcher (start/stop -i N); default ${px4_sitl.ENV_VAR}. "
                        "PX4 is started on a free instance (>= 1, or --instance) and stopped after the flight. "
                        "Without it, --profile px4 flies a PX4 already running on --instance")
    p.add_argument("--timeout", type=float, default=240.0, help="give up after this many seconds (240)")
    p.add_argument("--port-base", type=int, help="Zenoh loopback mesh base port (default 7450)")
    p.add_argument("--vehicle", default="1", help="vehicle id (default 1)")
    p.add_argument("--instance", type=int, default=None,
                   help=f"PX4 SITL instance i: the autopilot binds {px4_sitl.API_PX4_PORT_BASE}+i and sends to "
                        f"{px4_sitl.API_REMOTE_PORT_BASE}+i (default: the sim "
                        "the first free instance from 0, --px4-sitl the first free from 1, a running PX4 0)")
    p.add_argument("--seed", type=int, default=1, help="sim random seed (default 1)")
    p.add_argument("--credentials", type=Path, metavar="DIR",
                   help="the deployment's credentials (flightstack credentials DIR); default: fresh ones in the "
                   "flight folder, so every service authenticates and the mesh's access control holds")
    p.add_argument("--verbose", action="store_true", help="print every service's log lines too")
    p.add_argument("--no-px4-hold", action="store_true",
                   help="with real PX4, do not also fly PX4's own offboard position hold of the same mission "
                        "(the baseline our hold must beat) after ours")
    p.add_argument("--mission", metavar="NAME|FILE",
                   help="the mission to fly: a shipped mission's name (sitl, goto, windy, quality, steps, hover) or a "
                        ".toml/.yaml/.json file (default: compose.yaml's, sitl); its wind, if it says one, blows "
                        "in the sim")
    p.add_argument("--airframe", action="append", default=[], metavar="KEY=VALUE",
                   help="another vehicle, in the sim and on real PX4 SIH alike (repeatable): "
                        f"{', '.join(px4_sitl.SIH_AIRFRAME_PARAMS)} "
                        f"(SIH's {', '.join(px4_sitl.SIH_AIRFRAME_PARAMS.values())}), "
                        "e.g. --airframe mass_kg=1.4 --airframe max_thrust_n=8; nothing of it is told to the "
                        "estimator or the controller")
    p.add_argument("--wind", metavar="SPEED[@FROM_DEG][,gust=RMS]",
                   help="wind in the sim: SPEED m/s from FROM_DEG (clockwise from north, default 0), plus "
                        "turbulence of RMS m/s per axis (first-order Gauss-Markov, 2 s, seeded by --seed), e.g. "
                        "5@270,gust=1 (wins over the mission's wind; SIH has no wind, so not with real PX4)")
    p.add_argument("--env", action="append", default=[], metavar="KEY=VALUE",
                   help="extra environment for every service (repeatable; wins over the flight's own settings)")
    p.add_argument("--service-args", action="append", default=[], metavar="SERVICE=ARGS",
                   help="extra command-line arguments for one service, e.g. 'sim=--imu-hz 1000' or "
                        "'controller=--mission my.yaml' (repeatable; appended, so they win over compose.yaml's)")
    return p


def _resolve_px4(args) -> tuple[px4_sitl.Px4Install | None, int]:
    """Which PX4 flies: (an install to start, instance) or (None, instance of a running PX4).
    Raises Px4SitlError with the reason."""
    install = px4_sitl.find_install(args.px4_sitl)
    if install is not None:
        return install, args.instance if args.instance is not None else px4_sitl.pick_instance()
    instance = args.instance if args.instance is not None else 0
    if not px4_sitl.px4_running(instance):
        raise px4_sitl.Px4SitlError(
            f"no PX4 SITL runs on instance {instance} (nothing bound to UDP {px4_sitl.api_port_px4(instance)}) and "
            f"none is given to start: pass --px4-sitl PATH or set {px4_sitl.ENV_VAR} (a PX4 SITL build folder or a "
            "px4-sitl launcher), or start PX4 yourself (make px4_sitl sihsim_quadx in PX4-Autopilot)")
    return None, instance


def _airframe(pairs: list[str]) -> dict[str, float]:
    """``--airframe KEY=VALUE`` pairs, validated by the sim's own parameter checks."""
    out: dict[str, float] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or key not in px4_sitl.SIH_AIRFRAME_PARAMS:
            raise ConfigError(f"--airframe {pair!r}: expected KEY=VALUE with KEY one of "
                              f"{', '.join(px4_sitl.SIH_AIRFRAME_PARAMS)}")
        try:
            out[key] = float(value)
        except ValueError:
            raise ConfigError(f"--airframe {pair!r}: {value!r} is not a number") from None
    try:
        SimParams.from_mapping(out)
    except ValueError as exc:
        raise ConfigError(f"--airframe: {exc}") from None
    return out


def vehicle_truth(airframe: dict[str, float]) -> dict:
    """The vehicle the flight flies (the sim's parameters are SIH's defaults), as the report puts it
    beside what the estimator identified."""
    p = SimParams.from_mapping(airframe)
    weight = p.mass_kg * p.gravity_m_s2
    return {"mass_kg": p.mass_kg, "max_thrust_n": p.max_thrust_n, "drag_n_per_m_s": p.drag_n_per_m_s,
            "motor_tau_s": p.motor_tau_s, "ixx_kg_m2": p.ixx_kg_m2, "iyy_kg_m2": p.iyy_kg_m2, "izz_kg_m2": p.izz_kg_m2,
            "hover_thrust": p.hover_thrust(), "thrust_to_weight": 4.0 * p.max_thrust_n / weight,
            "thrust_gain_m_s2": 4.0 * p.max_thrust_n / p.mass_kg, "drag_xy_1_s": p.drag_n_per_m_s / p.mass_kg}


def _sim_params_file(flight_dir: Path, airframe: dict[str, float], wind) -> Path | None:
    """The sim's parameter file for this flight's vehicle and wind (None: the defaults)."""
    if not airframe and wind is None:
        return None
    lines = [f"{k} = {v!r}" for k, v in airframe.items()]
    if wind is not None:
        n, e, d = wind.ned_m_s()
        lines += [f"wind_ned_m_s = [{n!r}, {e!r}, {d!r}]", f"gust_std_m_s = {wind.gust_rms_m_s!r}",
                  f"gust_tau_s = {wind.gust_tau_s!r}"]
    path = flight_dir / "sim_params.toml"
    path.write_text("# the vehicle and wind of this flight (flightstack sitl --airframe / --wind / the mission)\n"
                    + "\n".join(lines) + "\n")
    return path


def _credentials(given: Path | None, flight_dir: Path, vehicle: str) -> Path:
    """The given credentials folder (checked: the operator's and this vehicle's controller's
    files), or fresh ones for this flight's vehicle alone."""
    if given is not None:
        for name in (security.OPERATOR, security.identity(CONTROLLER, vehicle)):
            security.identity_files(given.resolve(), name)  # raises with the file named
        return given.resolve()
    folder = flight_dir / "credentials"
    if not (folder / security.CA_CERT).exists():
        security.create(folder, vehicles=(vehicle,))
    return folder


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    out = sys.stdout
    profiles = args.profile
    try:
        compose = launcher.load_compose(args.compose)
        known = launcher.profiles_of(compose) | {"px4-uorb"}
        extra_env = launcher.parse_env_pairs(args.env, launcher.known_env(compose))
    except launcher.ComposeError as exc:
        print(f"flightstack sitl: {exc}", file=sys.stderr)
        return 2
    unknown = set(profiles or []) - known
    if unknown:  # refused before anything starts: never another flight than the one asked for
        print(f"flightstack sitl: unknown profile {', '.join(sorted(unknown))}; the profiles are "
              f"{', '.join(sorted(known))}", file=sys.stderr)
        return 2
    if args.px4_sitl and profiles is None:
        profiles = ["px4"]
    # px4-uorb: the px4 profile's services, the bridge on PX4's Zenoh module instead of MAVLink
    uorb = "px4-uorb" in (profiles or [])
    if uorb:
        profiles = sorted({"px4" if p == "px4-uorb" else p for p in profiles})
    try:
        if uorb and px4_sitl.find_install(args.px4_sitl) is None:
            raise px4_sitl.Px4SitlError(f"--profile px4-uorb starts PX4 itself, with its Zenoh module: pass "
                                        f"--px4-sitl PATH or set {px4_sitl.ENV_VAR}")
        if "px4" in (profiles or []):
            install, instance = _resolve_px4(args)
        else:
            # the sim takes the first instance whose ports are free: a PX4 of the user's on 0 stays untouched
            install, instance = None, args.instance if args.instance is not None else px4_sitl.pick_instance(first=0)
    except px4_sitl.Px4SitlError as exc:
        print(f"flightstack sitl: {exc}", file=sys.stderr)
        return 2
    try:
        airframe = _airframe(args.airframe)
        mission = load_mission(args.mission) if args.mission else None
        wind = parse_wind_flag(args.wind) if args.wind else (mission.wind if mission else None)
        if "px4" in (profiles or []) and wind is not None:
            if args.wind:
                raise ConfigError("PX4 SIH has no wind: --wind flies only in the sim (--profile sim)")
            out.write("note: PX4 SIH has no wind; the mission's wind blows only in the sim\n")
            wind = None
        if airframe and "px4" in (profiles or []) and install is None:
            raise ConfigError("--airframe on real PX4 sets SIH's parameters at boot: pass --px4-sitl PATH (or set "
                              f"{px4_sitl.ENV_VAR}) so the flight starts PX4 itself")
    except (ConfigError, MissionError) as exc:
        print(f"flightstack sitl: {exc}", file=sys.stderr)
        return 2
    flight_dir = args.output or Path("flights") / time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    flight_dir = flight_dir.resolve()
    flight_dir.mkdir(parents=True, exist_ok=True)
    truth_vehicle = vehicle_truth(airframe)
    try:
        env = dict(FLIGHTSTACK_FLIGHT_DIR=str(flight_dir), FLIGHTSTACK_VEHICLE=args.vehicle,
                   FLIGHTSTACK_INSTANCE=str(instance),
                   FLIGHTSTACK_MAVLINK_API_PORT=str(px4_sitl.api_port_remote(instance)),
                   FLIGHTSTACK_SEED=str(args.seed))
        env.update(extra_env)
        if args.port_base:
            env["FLIGHTSTACK_ZENOH_PORT_BASE"] = str(args.port_base)
        uorb_locator = ""
        if uorb:
            # the bridge's router for PX4 alone, beside the mesh's ports (never one the mesh dials)
            base = args.port_base or int(os.environ.get("FLIGHTSTACK_ZENOH_PORT_BASE") or DEFAULT_PORT_BASE)
            uorb_locator = f"tcp/127.0.0.1:{base + UORB_PORT_OFFSET}"
            env["FLIGHTSTACK_PX4_UORB"] = uorb_locator
        env["FLIGHTSTACK_CREDENTIALS"] = str(_credentials(args.credentials, flight_dir, args.vehicle))
        services = launcher.select(compose, profiles, None)
        if args.mission:
            mission_file = str(resolve_mission(args.mission))
            services = launcher.with_extra_args(services, "controller", ["--mission", mission_file])
        sim_params = _sim_params_file(flight_dir, airframe, wind) if "px4" not in (profiles or []) else None
        if sim_params is not None:
            services = launcher.with_extra_args(services, "sim", ["--params", str(sim_params)])
        services = launcher.apply_service_args(services, args.service_args)
        conf = build_config("flightstack-sitl", env={**os.environ, **env, "FLIGHTSTACK_LOG_LEVEL": "WARNING"})
    except (launcher.ComposeError, ConfigError, security.CredentialsError) as exc:
        print(f"flightstack sitl: {exc}", file=sys.stderr)
        return 2
    names = [s.name for s in services]
    if "controller" not in names:
        print("flightstack sitl: the selected profile has no controller to fly the mission", file=sys.stderr)
        return 2
    # a stack still alive on these ports (a killed run's, another user's) is named now, not found
    # out by a flight that waits a minute for an estimate and aborts
    # (the default loopback mesh only: listen endpoints of one's own are not ours to check; the
    # bridge's MAVLink port as this flight has it, --env FLIGHTSTACK_MAVLINK_API_PORT moving it)
    flight_env = {**os.environ, **env}
    base_raw, bridge_raw = flight_env.get("FLIGHTSTACK_ZENOH_PORT_BASE", ""), env["FLIGHTSTACK_MAVLINK_API_PORT"]
    conflict = ports.mesh_conflict(
        args.port_base or (int(base_raw) if base_raw.isdigit() else DEFAULT_PORT_BASE),
        [] if flight_env.get("FLIGHTSTACK_ZENOH_LISTEN") else names,
        {"the bridge's MAVLink port": int(bridge_raw)} if bridge_raw.isdigit() else {})
    if conflict:
        print(f"flightstack sitl: {conflict}", file=sys.stderr)
        return 2
    # real PX4: PX4's own offboard position hold flies the same mission after ours, for comparison
    peer = "px4" in (profiles or []) and not args.no_px4_hold

    out.write(f"flight folder {flight_dir}\n")
    px4: px4_sitl.Px4Process | None = None

    def boot() -> px4_sitl.Px4Process | None:
        if install is None:
            return None
        out.write(f"starting PX4 SITL instance {instance} from {install}\n")
        out.flush()
        sih = {px4_sitl.SIH_AIRFRAME_PARAMS[k]: v for k, v in airframe.items()}
        proc = px4_sitl.start(install, instance, params={**px4_sitl.FLIGHT_PARAMS, **sih})
        if install.kind == "launcher":  # a launcher boots PX4 stock: the vehicle is set live
            for name, value in sih.items():
                px4_sitl.set_param(proc, name, value)
        if sih:
            out.write(f"PX4 SIH vehicle: {', '.join(f'{k} {v:g}' for k, v in sih.items())}\n")
        out.write(f"PX4 SITL instance {instance} up in {proc.boot_s:.1f} s (pid {proc.pid}, log {proc.log_path})\n")
        return proc

    def link_px4(svc: Service) -> None:
        """uORB: once the bridge (PX4's router) is up, PX4's Zenoh module connects to it."""
        if not uorb or px4 is None:
            return
        end = time.monotonic() + 20.0
        while "px4_bridge" not in svc.alive_services(timeout_s=0.5):
            if time.monotonic() > end:
                raise px4_sitl.Px4SitlError("the bridge did not come up within 20 s: PX4's Zenoh module not started")
        px4_sitl.start_zenoh(px4, uorb_locator, UORB_EXTRA_PUBLISHERS)
        out.write(f"PX4's Zenoh module connected to the bridge at {uorb_locator} (uORB)\n")

    def shutdown(proc: px4_sitl.Px4Process | None, folder: Path) -> None:
        if proc is not None:
            proc.stop()
            try:
                shutil.copyfile(proc.log_path, folder / "px4.log")
            except OSError:
                pass

    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, _on_signal)
    try:
        px4 = boot()
        code, summary = _fly(args, services, env, conf, flight_dir, out, linked=link_px4,
                             px4_link="uorb" if uorb else "mavlink", vehicle_truth=truth_vehicle)
        if not peer or summary is None:
            return code
        if INTERRUPTED.is_set():
            out.write("interrupted: PX4's own position hold not flown\n")
            return code
        # a fresh boot for PX4's flight too (when we start PX4): EKF2 drifts on the ground, and both
        # flights should start from the same state
        peer_dir = flight_dir / "px4_hold"
        peer_dir.mkdir(exist_ok=True)
        if install is not None:
            shutdown(px4, flight_dir)
            px4 = None
            px4 = boot()
        out.write("\nnow PX4's own offboard position hold flies the same mission (the baseline)\n")
        peer_env = {**env, "FLIGHTSTACK_FLIGHT_DIR": str(peer_dir)}
        _, peer_summary = _fly(args, launcher.with_extra_args(services, "controller", ["--setpoints", "position"]),
                               peer_env, conf, peer_dir, out, goals=Goals(), px4_flies=True, linked=link_px4,
                               px4_link="uorb" if uorb else "mavlink", vehicle_truth=truth_vehicle)
        summary = report.compare_with_px4(flight_dir, summary, peer_summary, args.vehicle)
        report.print_comparison(summary, out)
        return 0 if summary["passed"] else 1
    except px4_sitl.Px4SitlError as exc:
        print(f"flightstack sitl: {exc}", file=sys.stderr)
        return 1
    except Interrupted as exc:
        print(f"flightstack sitl: interrupted ({exc}) before a flight: stopping PX4", file=sys.stderr)
        return 130
    finally:
        # the PX4 still running flew the last flight: its log goes with that flight's folder
        shutdown(px4, flight_dir / "px4_hold" if (flight_dir / "px4_hold").exists() else flight_dir)


# set by SIGINT / SIGTERM / SIGHUP: a flight in progress ends (lands, its report written), no other starts
INTERRUPTED = threading.Event()
_FLYING: list[threading.Event] = []  # the stop event of the flight in progress (to its report's end)


class Interrupted(Exception):
    """A signal while no flight was in progress (booting PX4, between flights): unwind, stop all."""


def _on_signal(signum: int, _frame: object) -> None:
    first = not INTERRUPTED.is_set()
    INTERRUPTED.set()
    if _FLYING:
        _FLYING[-1].set()
    elif first:  # a second signal while unwinding (stopping PX4) lets the unwinding finish
        raise Interrupted(signal.Signals(signum).name)


def _fly(args, services, env, conf, flight_dir: Path, out, goals: Goals | None = None,
         px4_flies: bool = False, linked=None, px4_link: str = "mavlink",
         vehicle_truth: dict | None = None) -> tuple[int, dict | None]:
    """One flight of the stack from compose.yaml; (exit code, summary or None)."""
    names = [s.name for s in services]
    out.write(f"starting {', '.join(names)} from {args.compose.name}\n")
    stop = threading.Event()
    if INTERRUPTED.is_set():
        return 1, None
    _FLYING.append(stop)  # a signal from here to the report's end stops this flight (a landing)
    try:
        return _fly_until_reported(args, services, env, conf, flight_dir, out, stop, goals, px4_flies, linked,
                                   px4_link, vehicle_truth)
    finally:
        _FLYING.remove(stop)


def _fly_until_reported(args, services, env, conf, flight_dir: Path, out, stop: threading.Event, goals, px4_flies,
                        linked, px4_link, vehicle_truth) -> tuple[int, dict | None]:
    with open(flight_dir / "stack.log", "w") as log:
        tee = Tee(log, out) if args.verbose else log
        stack = launcher.Launcher(services, env, out=tee, exit_code_from="controller", color=False)
        progress = Progress(out)
        with Service("flightstack-sitl", conf, install_signal_handlers=False) as svc:
            svc.subscribe(keys.VEHICLE_STATUS, progress.on("vehicle"))
            svc.subscribe(keys.CONTROLLER_STATUS, progress.on("controller"))
            svc.subscribe(keys.ESTIMATOR_STATE, progress.on("estimate"))
            for topic in keys.TRUTH_TOPICS:
                svc.subscribe(topic, progress.on("truth"))
            svc.subscribe(keys.STATUSTEXT, progress.on("text"))
            try:
                stack.start()
            except launcher.ComposeError as exc:
                out.write(f"flightstack sitl: {exc}\n")
                return 1, None
            if linked is not None:
                try:
                    linked(svc)
                except px4_sitl.Px4SitlError as exc:
                    progress.event(str(exc))
                    stack.stop_reason = str(exc)
                    stop.set()
            result: dict[str, int] = {}
            waiter = threading.Thread(target=lambda: result.setdefault("code", stack.wait(stop)), daemon=True)
            waiter.start()
            deadline = time.monotonic() + args.timeout
            next_line = time.monotonic() + 1.0
            while waiter.is_alive():
                waiter.join(0.1)
                if time.monotonic() >= next_line and waiter.is_alive():
                    out.write(progress.line() + "\n")
                    out.flush()
                    next_line += 1.0
                if time.monotonic() > deadline and not stop.is_set():
                    progress.event(f"timeout: the mission did not finish within {args.timeout:.0f} s")
                    stack.stop_reason = f"timeout after {args.timeout:.0f} s"
                    stop.set()
    out.write(stack.report() + "\n")
    controller_rc = stack.procs["controller"].returncode
    if not (flight_dir / "recording.mcap").exists():
        out.write("no recording was written (did the recorder start?)\n")
        return 1, None
    try:
        summary = report.write_report(flight_dir, args.vehicle, controller_rc, goals or Goals(),
                                      stack_code=result.get("code", 1), px4_link=px4_link,
                                      vehicle_truth=vehicle_truth)
    except Exception as exc:  # an unfinished or corrupt MCAP file, most likely
        out.write(f"the recording {flight_dir / 'recording.mcap'} cannot be read: {type(exc).__name__}: {exc}\n")
        return 1, None
    if stop.is_set() and not stack.stop_reason:
        summary["passed"] = False  # interrupted (Ctrl-C)
    report.print_summary(summary, out, "PX4's own position hold" if px4_flies else "our stack")
    out.write(f"report: {flight_dir / 'summary.json'}  plot: {summary['plot']}\n")
    return (0 if summary["passed"] else 1), summary
