"""The controller's configuration: the mission, the sequencer's and the control law's settings
(each with its unit and default in its dataclass), parameter files (TOML or YAML) layered under
the command line, and the checks that name a bad setting (ConfigError)."""

from __future__ import annotations

import argparse
import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from services.controller.altitude import AltitudeGains, HorizontalGains
from services.controller.mission import MAX_ALTITUDE_M, Mission, MissionError, load_mission, simple_mission
from services.controller.sequencer import SETPOINT_KINDS, SequencerConfig
from services.runtime import ConfigError, RuntimeConfig, add_runtime_args, build_config

EXIT_MISSION_FAILED = 3
EXIT_CONFIG = 2


@dataclass
class ControllerConfig:
    """Everything the controller runs with (units in the names)."""

    runtime: RuntimeConfig
    mission: Mission
    sequencer: SequencerConfig = field(default_factory=SequencerConfig)
    altitude: AltitudeGains = field(default_factory=AltitudeGains)
    horizontal: HorizontalGains = field(default_factory=HorizontalGains)
    tick_hz: float = 50.0  # timer for staleness checks, retries, idle setpoints and status
    query_margin_s: float = 2.0  # the Zenoh query waits the bridge's timeout plus this
    stay: bool = False  # keep running (and publishing status) after the mission ends
    command_workers: int = 2
    # on SIGTERM / stop in flight the sequencer keeps running (LAND, its retries and confirmation,
    # or disarming) until it is done or this long, then the process exits: fits a 10 s grace period
    stop_timeout_s: float = 8.0
    # nothing fed to the sequencer (not even a tick) for this long: the process itself was stopped
    stall_gap_s: float = 0.15


def _field_kind(f: dataclasses.Field) -> str:
    """'bool', 'int', 'float' (also ``float | None``) or 'other', from the field's annotation."""
    t = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
    t = t.replace(" ", "")
    if t == "bool":
        return "bool"
    if t == "int":
        return "int"
    if t in ("float", "float|None", "None|float", "Optional[float]"):
        return "float"
    return "other"


def _apply_overrides(obj: Any, table: Any, section: str) -> None:
    if not isinstance(table, dict):
        raise ConfigError(f"parameter file section [{section}] must be a table")
    names = {f.name: f for f in dataclasses.fields(obj)}
    for k, v in table.items():
        if k not in names:
            raise ConfigError(f"parameter file [{section}]: unknown parameter {k!r} "
                              f"(known: {', '.join(sorted(names))})")
        kind = _field_kind(names[k])
        cur = getattr(obj, k)
        where = f"parameter file [{section}] {k}"
        if kind == "bool":
            if not isinstance(v, bool):
                raise ConfigError(f"{where}: expected true or false, got {v!r}")
        elif kind == "int":
            if isinstance(v, bool) or not isinstance(v, int):
                raise ConfigError(f"{where}: expected an integer, got {v!r}"
                                  + (" (write it without a decimal point)" if isinstance(v, float) else ""))
        elif kind == "float":
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise ConfigError(f"{where}: expected a number, got {v!r}")
            v = float(v)
        elif not isinstance(v, type(cur)):
            raise ConfigError(f"{where}: expected {type(cur).__name__}, got {v!r}")
        setattr(obj, k, v)


def load_parameters(path: str | Path, conf: ControllerConfig) -> None:
    """Override gains and timings from a TOML/YAML file with [altitude], [horizontal], [sequencer]."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"parameter file {p} does not exist")
    try:
        doc = tomllib.loads(p.read_text()) if p.suffix.lower() == ".toml" else yaml.safe_load(p.read_text())
    except (tomllib.TOMLDecodeError, yaml.YAMLError) as exc:
        raise ConfigError(f"parameter file {p} does not parse: {exc}") from None
    if not isinstance(doc, dict):
        raise ConfigError(f"parameter file {p} must hold tables [altitude], [horizontal], [sequencer]")
    for section, obj in (("altitude", conf.altitude), ("horizontal", conf.horizontal), ("sequencer", conf.sequencer)):
        if section in doc:
            _apply_overrides(obj, doc.pop(section), section)
    if doc:
        raise ConfigError(f"parameter file {p}: unknown section(s) {', '.join(sorted(doc))}")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="flightstack controller",
        description=(
            "Cascaded altitude control and the offboard sequencer: waits for the link and a healthy "
            "estimate, streams idle setpoints, asks PX4 for OFFBOARD, arms, flies the mission, lands, "
            "disarms. Every refusal is retried with backoff and explained from PX4's ack and status "
            "texts. Exit status: 0 mission flown, 3 mission failed or aborted, 2 bad configuration."
        ),
        epilog=(
            "examples:\n"
            "  flightstack controller                          take off to 2 m, hold 5 s, land\n"
            "  flightstack controller --takeoff-alt 5 --hold 20 --steps 2,5 --position-hold\n"
            "  flightstack controller --mission services/controller/missions/steps.yaml\n"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    m = p.add_argument_group("mission (a file, or the flags below)")
    m.add_argument("--mission", metavar="FILE", help="mission file (.toml, .yaml); overrides the flags below")
    m.add_argument("--takeoff-alt", type=float, default=2.0, metavar="M",
                   help="take-off altitude above the take-off point, m (default 2)")
    m.add_argument("--hold", type=float, default=5.0, metavar="S", help="hold after take-off, s (default 5)")
    m.add_argument("--steps", default="", metavar="M[,M...]",
                   help="altitude steps after the hold, m above the take-off point, e.g. 5,2")
    m.add_argument("--step-hold", type=float, default=5.0, metavar="S", help="hold after each step, s (default 5)")
    m.add_argument("--position-hold", action="store_true",
                   help="hold x, y from PX4's local position (small tilt commands); default: level")
    m.add_argument("--max-altitude", type=float, default=30.0, metavar="M",
                   help=f"refuse missions above this altitude, m (default 30, at most {MAX_ALTITUDE_M:g})")
    m.add_argument("--stay", action="store_true",
                   help="keep running after the mission ends (until SIGTERM) instead of exiting")
    s = p.add_argument_group("sequencing")
    s.add_argument("--setpoints", choices=SETPOINT_KINDS, default=SequencerConfig.setpoint_kind,
                   help="attitude: our altitude cascade flies (SET_ATTITUDE_TARGET); position: PX4's own position "
                        "controller flies the same mission on its local position (SET_POSITION_TARGET_LOCAL_NED) "
                        "and PX4's LAND mode lands: the baseline to compare with (attitude)")
    s.add_argument("--estimate-timeout-ms", type=float, default=SequencerConfig.estimate_timeout_s * 1000,
                   help="estimate older than this (local receive time) is stale: failsafe LAND in flight; shorter "
                        "holes are ridden through level at the hover thrust; below PX4's COM_OF_LOSS_T (1 s) "
                        f"({SequencerConfig.estimate_timeout_s * 1000:g})")
    s.add_argument("--ride-through-after-ms", type=float, default=SequencerConfig.ride_through_after_s * 1000,
                   help="no estimate for this long in flight: level attitude at the learnt hover thrust on fresh "
                        f"setpoints until estimates return ({SequencerConfig.ride_through_after_s * 1000:g})")
    s.add_argument("--stream-s", type=float, default=SequencerConfig.stream_s,
                   help=f"idle setpoints before asking for OFFBOARD, s ({SequencerConfig.stream_s:g})")
    s.add_argument("--max-retries", type=int, default=8, help="retries per step (mode, arm, disarm, land) (8)")
    s.add_argument("--backoff-s", type=float, default=0.5, help="first retry delay, doubling, s (0.5)")
    s.add_argument("--backoff-max-s", type=float, default=2.0, help="longest retry delay, s (2.0)")
    s.add_argument("--command-timeout-s", type=float, default=3.0,
                   help="the bridge's timeout per command (request timeout_s), s (3.0)")
    s.add_argument("--confirm-timeout-s", type=float, default=2.5,
                   help="an accepted mode/arm must show in the vehicle status within this, s (2.5)")
    s.add_argument("--min-px4-uptime-s", type=float, default=5.5,
                   help="start streaming once PX4's pre-arm checks pass (SYS_STATUS); if the autopilot does "
                        "not report them, once it has been up this long (PX4 refuses arming its first ~5 s); "
                        "0: no wait (5.5)")
    s.add_argument("--heartbeat-lead-s", type=float, default=SequencerConfig.heartbeat_lead_s,
                   help="time the stream so OFFBOARD is requested this long before PX4's 1 Hz heartbeat, for a "
                        "bridge that confirms modes only on those; 0: off (0)")
    s.add_argument("--start-timeout-s", type=float, default=60.0,
                   help="abort if link and estimate are not ready within this, s; 0 waits forever (60)")
    s.add_argument("--stop-timeout-s", type=float, default=8.0,
                   help="on SIGTERM in flight keep commanding LAND (retries, confirmed in the status) or "
                        "disarming for at most this long before exiting, s (8: fits a 10 s grace period)")
    c = p.add_argument_group("control")
    c.add_argument("--hover-thrust", type=float, default=0.5, help="initial hover-thrust estimate, 0..1 (0.5)")
    c.add_argument("--idle-thrust", type=float, default=SequencerConfig.idle_thrust,
                   help=f"thrust streamed on the ground before take-off, 0..1 ({SequencerConfig.idle_thrust:g})")
    c.add_argument("--land-speed", type=float, default=0.7, help="descent speed, m/s (0.7)")
    c.add_argument("--touchdown-speed", type=float, default=0.3, help="descent speed below 1.5 m, m/s (0.3)")
    c.add_argument("--yaw-deg", type=float, default=None,
                   help="heading to hold, deg; default: PX4's heading when streaming starts")
    c.add_argument("--params", metavar="FILE",
                   help="TOML/YAML with [altitude], [horizontal], [sequencer] tables overriding any gain or timing")
    c.add_argument("--tick-hz", type=float, default=50.0, help="sequencer timer rate, Hz (50)")
    add_runtime_args(p)
    return p


def config_from_args(args: argparse.Namespace) -> ControllerConfig:
    runtime = build_config("controller", args)
    try:
        if not 0 < args.max_altitude <= MAX_ALTITUDE_M:
            raise ConfigError(f"--max-altitude {args.max_altitude:g} must be within (0, {MAX_ALTITUDE_M:g}]")
        if args.mission:
            mission = load_mission(args.mission, args.max_altitude)
            if args.position_hold:
                mission = dataclasses.replace(mission, position_hold=True)
        else:
            try:
                steps = [float(x) for x in args.steps.split(",") if x.strip()]
            except ValueError:
                raise ConfigError(f"--steps {args.steps!r}: expected altitudes in m separated by commas") from None
            mission = simple_mission(args.takeoff_alt, args.hold, steps, args.step_hold, args.position_hold,
                                     args.max_altitude)
    except MissionError as exc:
        raise ConfigError(str(exc)) from None
    seqc = SequencerConfig(
        setpoint_kind=args.setpoints, estimate_timeout_s=args.estimate_timeout_ms / 1000.0, stream_s=args.stream_s,
        ride_through_after_s=args.ride_through_after_ms / 1000.0,
        max_retries=args.max_retries,
        backoff_s=args.backoff_s, backoff_max_s=args.backoff_max_s, command_timeout_s=args.command_timeout_s,
        confirm_timeout_s=args.confirm_timeout_s, start_timeout_s=args.start_timeout_s, idle_thrust=args.idle_thrust,
        min_px4_uptime_s=args.min_px4_uptime_s, heartbeat_lead_s=args.heartbeat_lead_s,
        land_speed_m_s=args.land_speed, touchdown_speed_m_s=args.touchdown_speed,
        yaw_rad=None if args.yaw_deg is None else math.radians(args.yaw_deg),
    )
    alt = AltitudeGains(hover_thrust=args.hover_thrust)
    conf = ControllerConfig(runtime=runtime, mission=mission, sequencer=seqc, altitude=alt, stay=args.stay,
                            tick_hz=args.tick_hz, stop_timeout_s=args.stop_timeout_s)
    if args.params:
        load_parameters(args.params, conf)
    if not 5.0 <= conf.tick_hz <= 500.0:
        raise ConfigError(f"--tick-hz {conf.tick_hz:g} must be within [5, 500]")
    if not (math.isfinite(conf.stop_timeout_s) and 0.0 < conf.stop_timeout_s <= 60.0):
        raise ConfigError(f"--stop-timeout-s {conf.stop_timeout_s:g} must be within (0, 60]")
    try:
        conf.sequencer.validate()
        conf.altitude.validate()
        conf.horizontal.validate()
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    return conf
