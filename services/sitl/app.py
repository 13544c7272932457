"""``flightstack sitl`` (``make sitl``): fly one full SITL flight and report on it.

Starts sim, bridge, estimator, controller and recorder from ``compose.yaml`` as local
processes, shows live progress, and when the controller has flown its mission (take-off, hover,
step, land) stops the stack and writes, under one folder per flight:

- ``summary.json``  the flight's numbers and checks (analysis.py), versions used;
- ``flight.png``    altitude, vertical speed, thrust and the mode / phase timeline;
- ``recording.mcap`` every key of the vehicle (open it in Foxglove);
- ``stack.log``     every service's log, prefixed with its name.

Exit code 0 only if the flight met its checks.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shutil
import signal
import sys
import threading
import time
from importlib import metadata
from pathlib import Path

from schemas import keys
from schemas.messages import (
    ControllerStatus,
    EstimatorState,
    GroundTruth,
    LocalPosition,
    Px4Attitude,
    VehicleStatus,
)
from services import __version__, launcher, px4_sitl
from services.recorder.mcap_sink import read_mcap
from services.runtime import ConfigError, Service, build_config, security
from services.sitl.analysis import Flight, Goals, analyse
from services.sitl.plot import plot_flight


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
                   help="compose profile: sim (the project's plant, default) or px4 (real PX4 SITL)")
    p.add_argument("--px4-sitl", metavar="PATH", default=None,
                   help=f"real PX4 SITL to start for this flight (implies --profile px4): a PX4 SITL build folder "
                        f"(bin/px4, etc/) or a px4-sitl launcher (start/stop -i N); default ${px4_sitl.ENV_VAR}. "
                        "PX4 is started on a free instance (>= 1, or --instance) and stopped after the flight. "
                        "Without it, --profile px4 flies a PX4 already running on --instance")
    p.add_argument("--timeout", type=float, default=240.0, help="give up after this many seconds (240)")
    p.add_argument("--port-base", type=int, help="Zenoh loopback mesh base port (default 7450)")
    p.add_argument("--vehicle", default="1", help="vehicle id (default 1)")
    p.add_argument("--instance", type=int, default=None,
                   help="PX4 SITL instance i: the autopilot binds 14580+i and sends to 14540+i (default: the sim "
                        "the first free instance from 0, --px4-sitl the first free from 1, a running PX4 0)")
    p.add_argument("--seed", type=int, default=1, help="sim random seed (default 1)")
    p.add_argument("--credentials", type=Path, metavar="DIR",
                   help="the deployment's credentials (flightstack credentials DIR); default: fresh ones in the "
                   "flight folder, so every service authenticates and the mesh's access control holds")
    p.add_argument("--verbose", action="store_true", help="print every service's log lines too")
    p.add_argument("--no-px4-hold", action="store_true",
                   help="with real PX4, do not also fly PX4's own offboard position hold of the same mission "
                        "(the baseline our hold must beat) after ours")
    p.add_argument("--env", action="append", default=[], metavar="KEY=VALUE",
                   help="extra environment for every service (repeatable; wins over the flight's own settings)")
    p.add_argument("--service-args", action="append", default=[], metavar="SERVICE=ARGS",
                   help="extra command-line arguments for one service, e.g. 'sim=--imu-hz 1000' or "
                        "'controller=--mission my.yaml' (repeatable; appended, so they win over compose.yaml's)")
    return p


class Progress:
    """Keeps the latest status of each kind and prints one line a second, plus events."""

    def __init__(self, out) -> None:
        self.out = out
        self.latest: dict[str, object] = {}
        self.t0 = time.monotonic()
        self._phase = ""
        self._lock = threading.Lock()

    def on(self, kind: str):
        def cb(msg) -> None:
            with self._lock:
                self.latest[kind] = msg
            if kind == "controller" and msg.phase != self._phase:
                self._phase = msg.phase
                self.event(f"phase {msg.phase}" + (f": {msg.reason}" if msg.reason else ""))
            elif kind == "text":
                self.event(f"PX4: {msg.text}")

        return cb

    def event(self, text: str) -> None:
        self.out.write(f"[{time.monotonic() - self.t0:6.1f} s] {text}\n")
        self.out.flush()

    def line(self) -> str:
        with self._lock:
            v: VehicleStatus | None = self.latest.get("vehicle")  # type: ignore[assignment]
            c: ControllerStatus | None = self.latest.get("controller")  # type: ignore[assignment]
            e: EstimatorState | None = self.latest.get("estimate")  # type: ignore[assignment]
            g: GroundTruth | None = self.latest.get("truth")  # type: ignore[assignment]
        parts = [f"[{time.monotonic() - self.t0:6.1f} s]"]
        parts.append(f"mode {v.nav_state_name}{' ARMED' if v.armed else ''}" if v else "mode ?")
        if c:
            step = f" / {c.mission_step_name}" if c.mission_step_name else ""
            parts.append(f"phase {c.phase}{step}")
            if math.isfinite(c.z_setpoint_ned_m):
                parts.append(f"setpoint {-c.z_setpoint_ned_m:5.2f} m")
            if math.isfinite(c.thrust):
                parts.append(f"thrust {c.thrust:4.2f}")
        if e:
            parts.append(f"alt(est) {-e.z_ned_m:5.2f} m")
        if g:
            parts.append(f"alt(true) {-g.position_ned_m[2]:5.2f} m")
        return "  ".join(parts)


def _versions() -> dict[str, str]:
    out = {"flightstack": __version__, "python": platform.python_version()}
    for dist in ("eclipse-zenoh", "pymavlink", "numpy", "msgspec", "mcap"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


def px4_as_reference(local: list[LocalPosition], attitude: list[Px4Attitude]) -> list[GroundTruth]:
    """Without a simulator's ground truth (real PX4 SITL or a vehicle), PX4's own estimate is the
    best reference there is: local position with the nearest attitude. On the ground means within
    3 cm of the boot altitude (PX4's land detector confirms a touchdown only about 1 s later)."""
    out = []
    ai = 0
    ground_z = local[0].z_ned_m if local else 0.0
    for lp in local:
        while ai + 1 < len(attitude) and attitude[ai + 1].t_us <= lp.t_us:
            ai += 1
        att = attitude[ai] if attitude else None
        out.append(GroundTruth(
            t_us=lp.t_us, pub_us=lp.pub_us,
            position_ned_m=(lp.x_ned_m, lp.y_ned_m, lp.z_ned_m),
            velocity_ned_m_s=(lp.vx_ned_m_s, lp.vy_ned_m_s, lp.vz_ned_m_s),
            q_wxyz=att.q_wxyz if att else (1.0, 0.0, 0.0, 0.0),
            roll_rad=att.roll_rad if att else 0.0, pitch_rad=att.pitch_rad if att else 0.0,
            yaw_rad=att.yaw_rad if att else 0.0, angular_velocity_frd_rad_s=(0.0, 0.0, 0.0),
            specific_force_frd_m_s2=(0.0, 0.0, 0.0), motor_thrust_n=(0.0, 0.0, 0.0, 0.0),
            on_ground=lp.z_ned_m >= ground_z - 0.03,
        ))
    return out


REPORT_RATE_HZ = 100.0  # the report judges estimates and setpoints at this resolution (decimated by receive time)


def load_flight(path: Path, vehicle: str) -> tuple[Flight, dict[str, int], str]:
    """The flight from its recording, and what the reference ("truth") is."""
    wanted = (keys.VEHICLE_STATUS, keys.GROUND_TRUTH, keys.PX4_GROUND_TRUTH, keys.LOCAL_POSITION, keys.ATTITUDE,
              keys.ESTIMATOR_STATE, keys.CONTROLLER_STATUS, keys.ATTITUDE_SETPOINT)
    counts: dict[str, int] = {}
    # only what the report uses, no covariances, and the loop's streams at most at the report's
    # resolution: a 30 min flight at 1 kHz (3.5 M estimates and setpoints) would not fit in memory
    loop_keys = (keys.ESTIMATOR_STATE.key(vehicle), keys.ATTITUDE_SETPOINT.key(vehicle))
    rec = read_mcap(path, topics={t.key(vehicle) for t in wanted}, counts=counts,
                    drop_fields=frozenset({"covariance"}), max_rate_hz=dict.fromkeys(loop_keys, REPORT_RATE_HZ))
    status = rec.get(keys.VEHICLE_STATUS.key(vehicle), [])
    truth, source = [], ""
    for topic, name in ((keys.GROUND_TRUTH, "sim ground truth"),
                        (keys.PX4_GROUND_TRUTH, "PX4 SIH ground truth (HIL_STATE_QUATERNION)")):
        truth = rec.get(topic.key(vehicle), [])
        if truth:
            source = name
            break
    local = rec.get(keys.LOCAL_POSITION.key(vehicle), [])
    attitude = rec.get(keys.ATTITUDE.key(vehicle), [])
    reference_is_px4 = not truth
    if reference_is_px4:
        truth = px4_as_reference(local, attitude)
        source = "PX4 local position (no simulator ground truth in the recording)"
    flight = Flight(
        truth=truth,
        estimates=rec.get(keys.ESTIMATOR_STATE.key(vehicle), []),
        vehicle=status,
        controller=rec.get(keys.CONTROLLER_STATUS.key(vehicle), []),
        setpoints=rec.get(keys.ATTITUDE_SETPOINT.key(vehicle), []),
        # PX4's own estimate, judged on the truth beside ours (not when it is the reference itself)
        px4_local=[] if reference_is_px4 else local,
        px4_attitude=[] if reference_is_px4 else attitude,
    )
    return flight, dict(sorted(counts.items())), source


def write_report(flight_dir: Path, vehicle: str, controller_code: int | None, goals: Goals,
                 stack_code: int | None = 0) -> dict:
    """summary.json and flight.png from the flight folder's recording. ``stack_code`` is the
    launcher's verdict (0: every service stopped cleanly and the controller succeeded)."""
    mcap_path = flight_dir / "recording.mcap"
    flight, counts, truth_source = load_flight(mcap_path, vehicle)
    summary = analyse(flight, goals)
    summary["truth_source"] = truth_source
    summary["controller_exit_code"] = controller_code
    summary["stack_exit_code"] = stack_code
    summary["recording"] = {"path": str(mcap_path), "messages_per_key": counts}
    summary["versions"] = _versions()
    summary["passed"] = bool(summary["passed"] and controller_code == 0 and stack_code == 0)
    try:
        plot_flight(flight, flight_dir / "flight.png", title=f"SITL flight {flight_dir.name}")
        summary["plot"] = str(flight_dir / "flight.png")
    except ValueError as exc:
        summary["plot"] = f"not drawn: {exc}"
    (flight_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    return summary


def _print_summary(s: dict, out, who: str = "our stack") -> None:
    def fmt(v, unit="", digits=3):
        return "n/a" if v is None else (f"{v:.{digits}f}{unit}" if isinstance(v, float) else f"{v}{unit}")

    rm = s.get("estimator_rmse") or {}
    out.write(
        f"\nflight summary ({who})\n"
        f"  reached OFFBOARD      {s['reached_offboard']}  (first setpoint to armed in OFFBOARD: "
        f"{fmt(s['time_to_offboard_s'], ' s', 2)})\n"
        f"  hover RMS error       {fmt(s['hover_rms_m'], ' m')}\n"
        f"  step overshoot        {fmt(s['step_overshoot_pct'], ' %', 1)}, "
        f"2% settling {fmt(s['settling_s'], ' s', 2)}\n"
        f"  touchdown speed       {fmt(s['touchdown_speed_m_s'], ' m/s', 2)}\n"
        f"  landed and disarmed   {s['landed_disarmed']}\n"
        f"  estimator RMSE        roll {fmt(rm.get('roll_deg'), ' deg', 2)}, "
        f"pitch {fmt(rm.get('pitch_deg'), ' deg', 2)}, "
        f"z {fmt(rm.get('z_m'), ' m')}, vz {fmt(rm.get('vz_m_s'), ' m/s')}\n"
        f"  checks                {', '.join(f'{k}={v}' for k, v in s['checks'].items())}\n"
        f"  result                {'PASSED' if s['passed'] else 'FAILED'}\n"
    )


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


def _credentials(given: Path | None, flight_dir: Path) -> Path:
    """The given credentials folder (checked), or fresh ones for this flight alone."""
    if given is not None:
        security.identity_files(given.resolve(), security.OPERATOR)  # raises with the file named
        return given.resolve()
    folder = flight_dir / "credentials"
    if not (folder / security.CA_CERT).exists():
        security.create(folder)
    return folder


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    out = sys.stdout
    profiles = args.profile
    if args.px4_sitl and profiles is None:
        profiles = ["px4"]
    try:
        if "px4" in (profiles or []):
            install, instance = _resolve_px4(args)
        else:
            # the sim takes the first instance whose ports are free: a PX4 of the user's on 0 stays untouched
            install, instance = None, args.instance if args.instance is not None else px4_sitl.pick_instance(first=0)
    except px4_sitl.Px4SitlError as exc:
        print(f"flightstack sitl: {exc}", file=sys.stderr)
        return 2
    flight_dir = args.output or Path("flights") / time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    flight_dir = flight_dir.resolve()
    flight_dir.mkdir(parents=True, exist_ok=True)
    try:
        env = dict(FLIGHTSTACK_FLIGHT_DIR=str(flight_dir), FLIGHTSTACK_VEHICLE=args.vehicle,
                   FLIGHTSTACK_INSTANCE=str(instance),
                   FLIGHTSTACK_MAVLINK_API_PORT=str(px4_sitl.api_port_remote(instance)),
                   FLIGHTSTACK_SEED=str(args.seed))
        env.update(launcher.parse_env_pairs(args.env))
        if args.port_base:
            env["FLIGHTSTACK_ZENOH_PORT_BASE"] = str(args.port_base)
        env["FLIGHTSTACK_CREDENTIALS"] = str(_credentials(args.credentials, flight_dir))
        services = launcher.select(launcher.load_compose(args.compose), profiles, None)
        services = launcher.apply_service_args(services, args.service_args)
        conf = build_config("flightstack-sitl", env={**os.environ, **env, "FLIGHTSTACK_LOG_LEVEL": "WARNING"})
    except (launcher.ComposeError, ConfigError, security.CredentialsError) as exc:
        print(f"flightstack sitl: {exc}", file=sys.stderr)
        return 2
    names = [s.name for s in services]
    if "controller" not in names:
        print("flightstack sitl: the selected profile has no controller to fly the mission", file=sys.stderr)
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
        proc = px4_sitl.start(install, instance)
        out.write(f"PX4 SITL instance {instance} up in {proc.boot_s:.1f} s (pid {proc.pid}, log {proc.log_path})\n")
        return proc

    def shutdown(proc: px4_sitl.Px4Process | None, folder: Path) -> None:
        if proc is not None:
            proc.stop()
            try:
                shutil.copyfile(proc.log_path, folder / "px4.log")
            except OSError:
                pass

    try:
        px4 = boot()
        code, summary = _fly(args, services, env, conf, flight_dir, out)
        if not peer or summary is None:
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
                               peer_env, conf, peer_dir, out, goals=Goals(), px4_flies=True)
        summary = compare_with_px4(flight_dir, summary, peer_summary, args.vehicle)
        _print_comparison(summary, out)
        return 0 if summary["passed"] else 1
    except px4_sitl.Px4SitlError as exc:
        print(f"flightstack sitl: {exc}", file=sys.stderr)
        return 1
    finally:
        # the PX4 still running flew the last flight: its log goes with that flight's folder
        shutdown(px4, flight_dir / "px4_hold" if (flight_dir / "px4_hold").exists() else flight_dir)


def compare_with_px4(flight_dir: Path, ours: dict, theirs: dict | None, vehicle: str) -> dict:
    """Put PX4's own flight beside ours in summary.json (and comparison.png): flight quality on the
    same truth, and each estimator's error. The check ``hold_better_than_px4``: our hold RMS is lower."""
    keep = ("hover_rms_m", "step_overshoot_pct", "settling_s", "touchdown_speed_m_s", "time_to_offboard_s",
            "landed_disarmed", "mission_success", "px4_estimate_rmse", "controller_final_reason")
    peer = {k: (theirs or {}).get(k) for k in keep}
    peer["flew"] = theirs is not None
    ours["px4_hold"] = peer
    mine, px4 = ours.get("hover_rms_m"), peer.get("hover_rms_m")
    better = mine is not None and px4 is not None and math.isfinite(mine) and math.isfinite(px4) and mine < px4
    ours["checks"]["hold_better_than_px4"] = bool(better)
    ours["passed"] = bool(ours["passed"] and better)
    try:
        ours["comparison_plot"] = str(plot_comparison(flight_dir, flight_dir / "px4_hold", vehicle))
    except (OSError, ValueError) as exc:
        ours["comparison_plot"] = f"not drawn: {exc}"
    (flight_dir / "summary.json").write_text(json.dumps(ours, indent=2, default=str) + "\n")
    return ours


def plot_comparison(ours_dir: Path, px4_dir: Path, vehicle: str) -> Path:
    from services.sitl.plot import plot_side_by_side

    a, _, _ = load_flight(ours_dir / "recording.mcap", vehicle)
    b, _, _ = load_flight(px4_dir / "recording.mcap", vehicle)
    return plot_side_by_side(a, b, ours_dir / "comparison.png")


def _print_comparison(s: dict, out) -> None:
    p = s["px4_hold"]

    def f(v, unit, digits=3):
        return "n/a" if v is None else f"{v:.{digits}f}{unit}" if isinstance(v, float) else str(v)

    # each estimator on the same flight (ours): our EKF against PX4's EKF2
    ours_e, px4_e = s.get("estimator_rmse") or {}, s.get("px4_estimate_rmse") or {}
    out.write(
        "\nour stack against PX4's own position hold (same mission, judged on SIH's ground truth)\n"
        f"  hold RMS              ours {f(s.get('hover_rms_m'), ' m')}   PX4 {f(p.get('hover_rms_m'), ' m')}\n"
        f"  step overshoot        ours {f(s.get('step_overshoot_pct'), ' %', 1)}   "
        f"PX4 {f(p.get('step_overshoot_pct'), ' %', 1)}\n"
        f"  2% settling           ours {f(s.get('settling_s'), ' s', 2)}   PX4 {f(p.get('settling_s'), ' s', 2)}\n"
        f"  touchdown speed       ours {f(s.get('touchdown_speed_m_s'), ' m/s', 2)}   "
        f"PX4 {f(p.get('touchdown_speed_m_s'), ' m/s', 2)}\n"
        f"  estimate z RMSE       ours {f(ours_e.get('z_m'), ' m')}   EKF2 {f(px4_e.get('z_m'), ' m')}\n"
        f"  estimate roll/pitch   ours {f(ours_e.get('roll_deg'), '', 2)}/{f(ours_e.get('pitch_deg'), ' deg', 2)}   "
        f"EKF2 {f(px4_e.get('roll_deg'), '', 2)}/{f(px4_e.get('pitch_deg'), ' deg', 2)}\n"
        f"  result                {'PASSED' if s['passed'] else 'FAILED'} "
        f"(hold better than PX4's: {s['checks'].get('hold_better_than_px4')})\n"
        f"  comparison plot       {s.get('comparison_plot')}\n"
    )


def _fly(args, services, env, conf, flight_dir: Path, out, goals: Goals | None = None,
         px4_flies: bool = False) -> tuple[int, dict | None]:
    """One flight of the stack from compose.yaml; (exit code, summary or None)."""
    names = [s.name for s in services]
    out.write(f"starting {', '.join(names)} from {args.compose.name}\n")
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    with open(flight_dir / "stack.log", "w") as log:
        tee = _Tee(log, out) if args.verbose else log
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
        summary = write_report(flight_dir, args.vehicle, controller_rc, goals or Goals(),
                               stack_code=result.get("code"))
    except Exception as exc:  # an unfinished or corrupt MCAP file, most likely
        out.write(f"the recording {flight_dir / 'recording.mcap'} cannot be read: {type(exc).__name__}: {exc}\n")
        return 1, None
    if stop.is_set() and not stack.stop_reason:
        summary["passed"] = False  # interrupted (Ctrl-C)
    _print_summary(summary, out, "PX4's own position hold" if px4_flies else "our stack")
    out.write(f"report: {flight_dir / 'summary.json'}  plot: {summary['plot']}\n")
    return (0 if summary["passed"] else 1), summary


class _Tee:
    def __init__(self, *streams) -> None:
        self.streams = streams

    def write(self, s: str) -> None:
        for st in self.streams:
            st.write(s)

    def flush(self) -> None:
        for st in self.streams:
            st.flush()

    def isatty(self) -> bool:
        return False
