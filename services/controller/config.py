"""The controller's configuration: the mission, the sequencer's and the control law's settings
(each with its unit and default in its dataclass), parameter files (TOML or YAML) layered under
the command line, and the checks that name a bad setting (ConfigError)."""

from __future__ import annotations

import argparse
import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from services.controller.actions import SETPOINT_KINDS
from services.controller.altitude import AltitudeGains
from services.controller.horizontal import HorizontalGains
from services.controller.mission import (
    MAX_ALTITUDE_M,
    Mission,
    MissionError,
    load_mission,
    shipped_missions,
    simple_mission,
)
from services.controller.sequencer_config import SequencerConfig
from services.runtime import ConfigError, RuntimeConfig, add_runtime_args, build_config, settings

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


def load_parameters(path: str | Path, conf: ControllerConfig) -> None:
    """Override gains and timings from a TOML/YAML/JSON file with [altitude], [horizontal], [sequencer]."""
    doc = settings.read_table(path, "parameter file")
    for section, obj in (("altitude", conf.altitude), ("horizontal", conf.horizontal), ("sequencer", conf.sequencer)):
        if section in doc:
            settings.override(obj, doc.pop(section), f"parameter file [{section}]")
    if doc:
        raise ConfigError(f"parameter file {path}: unknown section(s) {', '.join(sorted(doc))}")


# The flags that set a layered setting: dest -> (section, field, flag value -> field value). Their
# defaults are the dataclasses' (argparse leaves an unset flag out), so a --params file sits
# between the defaults and the flags.
_LAYERED: dict[str, tuple[str, str, Any]] = {
    "setpoints": ("sequencer", "setpoint_kind", None),
    "estimate_timeout_ms": ("sequencer", "estimate_timeout_s", lambda v: v / 1000.0),
    "ride_through_after_ms": ("sequencer", "ride_through_after_s", lambda v: v / 1000.0),
    **{name: ("sequencer", name, None) for name in (
        "stream_s", "max_retries", "backoff_s", "backoff_max_s", "command_timeout_s", "confirm_timeout_s",
        "min_px4_uptime_s", "heartbeat_lead_s", "start_timeout_s", "idle_thrust")},
    "land_speed": ("sequencer", "land_speed_m_s", None),
    "touchdown_speed": ("sequencer", "touchdown_speed_m_s", None),
    "yaw_deg": ("sequencer", "yaw_rad", math.radians),
    "hover_thrust": ("altitude", "hover_thrust", None),
    "tick_hz": ("controller", "tick_hz", None),
    "stop_timeout_s": ("controller", "stop_timeout_s", None),
}


def _layered(group: argparse._ArgumentGroup, flag: str, default: Any, kind: type | None = None,
             help: str = "", **kw: Any) -> None:
    """A flag whose default (shown in its help) is the dataclass's; left out when not given."""
    shown = "" if default is None else f" ({default:g})" if isinstance(default, float) else f" ({default})"
    kind = kind or (None if "choices" in kw else type(default))
    group.add_argument(flag, type=kind, default=argparse.SUPPRESS, help=help + shown, **kw)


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
    m.add_argument("--mission", metavar="FILE|NAME",
                   help="mission file (.toml, .yaml, .json; altitudes in m, durations in s) or a shipped mission "
                        f"({', '.join(shipped_missions())}); overrides the flags below")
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
    seq, alt = SequencerConfig(), AltitudeGains()
    top = {f.name: f.default for f in dataclasses.fields(ControllerConfig)}  # needs no runtime or mission
    s = p.add_argument_group("sequencing (defaults: SequencerConfig; a --params file overrides them, these flags "
                             "override the file)")
    _layered(s, "--setpoints", seq.setpoint_kind, choices=SETPOINT_KINDS,
             help="attitude: our altitude cascade flies (SET_ATTITUDE_TARGET); position: PX4's own position "
                  "controller flies the same mission on its local position (SET_POSITION_TARGET_LOCAL_NED) "
                  "and PX4's LAND mode lands: the baseline to compare with")
    _layered(s, "--estimate-timeout-ms", seq.estimate_timeout_s * 1000,
             help="estimate older than this (local receive time) is stale: failsafe LAND in flight; shorter "
                  "holes are ridden through level at the hover thrust; below PX4's COM_OF_LOSS_T (1 s)")
    _layered(s, "--ride-through-after-ms", seq.ride_through_after_s * 1000,
             help="no estimate for this long in flight: level attitude at the learnt hover thrust on fresh "
                  "setpoints until estimates return")
    _layered(s, "--stream-s", seq.stream_s, help="idle setpoints before asking for OFFBOARD, s")
    _layered(s, "--max-retries", seq.max_retries, help="retries per step (mode, arm, disarm, land)")
    _layered(s, "--backoff-s", seq.backoff_s, help="first retry delay, doubling, s")
    _layered(s, "--backoff-max-s", seq.backoff_max_s, help="longest retry delay, s")
    _layered(s, "--command-timeout-s", seq.command_timeout_s,
             help="the bridge's timeout per command (request timeout_s), s")
    _layered(s, "--confirm-timeout-s", seq.confirm_timeout_s,
             help="an accepted mode/arm must show in the vehicle status within this, s")
    _layered(s, "--min-px4-uptime-s", seq.min_px4_uptime_s,
             help="start streaming once PX4's pre-arm checks pass (SYS_STATUS); if the autopilot does not "
                  "report them, once it has been up this long (PX4 refuses arming its first ~5 s); 0: no wait")
    _layered(s, "--heartbeat-lead-s", seq.heartbeat_lead_s,
             help="time the stream so OFFBOARD is requested this long before PX4's 1 Hz heartbeat, for a "
                  "bridge that confirms modes only on those; 0: off")
    _layered(s, "--start-timeout-s", seq.start_timeout_s,
             help="abort if link and estimate are not ready within this, s; 0 waits forever")
    _layered(s, "--stop-timeout-s", top["stop_timeout_s"],
             help="on SIGTERM in flight keep commanding LAND (retries, confirmed in the status) or disarming "
                  "for at most this long before exiting, s (fits a 10 s grace period)")
    c = p.add_argument_group("control")
    _layered(c, "--hover-thrust", alt.hover_thrust, help="initial hover-thrust estimate, 0..1")
    _layered(c, "--idle-thrust", seq.idle_thrust, help="thrust streamed on the ground before take-off, 0..1")
    _layered(c, "--land-speed", seq.land_speed_m_s, help="descent speed, m/s")
    _layered(c, "--touchdown-speed", seq.touchdown_speed_m_s, help="descent speed below 1.5 m, m/s")
    _layered(c, "--yaw-deg", None, kind=float,
             help="heading to hold, deg; default: PX4's heading when streaming starts")
    c.add_argument("--params", metavar="FILE",
                   help="TOML/YAML/JSON with [altitude], [horizontal], [sequencer] tables overriding any gain or "
                        "timing (the flags above override the file)")
    _layered(c, "--tick-hz", top["tick_hz"], help="sequencer timer rate, Hz")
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
    conf = ControllerConfig(runtime=runtime, mission=mission, stay=args.stay)
    if args.params:
        load_parameters(args.params, conf)
    sections = {"sequencer": conf.sequencer, "altitude": conf.altitude, "controller": conf}
    for dest, (section, name, to_field) in _LAYERED.items():
        if hasattr(args, dest):
            value = getattr(args, dest)
            setattr(sections[section], name, to_field(value) if to_field else value)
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
