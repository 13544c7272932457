"""The bridge's configuration: every setting with its unit and default, the command line, and
the checks that name a bad flag (ConfigError). No I/O besides reading a signing key file."""

from __future__ import annotations

import argparse
import math
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path

from services.px4 import mavlink as mav
from services.px4.sitl import api_port_remote
from services.px4_bridge.gate import GateConfig
from services.px4_bridge.mavlink.transport import Endpoint, parse_connection
from services.runtime import ConfigError, RuntimeConfig, add_runtime_args, build_config

SERVICE = "px4_bridge"
DEFAULT_MAVLINK = f"udpin:127.0.0.1:{api_port_remote(0)}"  # PX4 SITL instance 0's API link


@dataclass
class BridgeConfig:
    """Everything the bridge needs besides the runtime (units in the names)."""

    runtime: RuntimeConfig
    mavlink: Endpoint
    heartbeat_type: str = "gcs"  # "gcs" (PX4 sends status texts only to GCS links) or "onboard"
    source_system: int = 245
    source_component: int = mav.MAV_COMP_ID_MISSIONPLANNER
    target_system: int | None = None  # learnt from the first PX4 heartbeat when None
    target_component: int = mav.MAV_COMP_ID_AUTOPILOT1
    heartbeat_period_s: float = 1.0
    link_timeout_s: float = 3.0
    # MAV_CMD_SET_MESSAGE_INTERVAL requests: (message id, name, rate Hz); 0 Hz leaves PX4's default
    streams: list[tuple[int, str, float]] = field(default_factory=list)
    request_streams: bool = True
    timesync_period_s: float = 1.0
    status_rate_hz: float = 10.0
    gate: GateConfig = field(default_factory=GateConfig)
    command_attempts: int = 3
    confirm_heartbeat: bool = True
    gcs_forward: Endpoint | None = None
    baro_source: str = "auto"  # "auto", "highres_imu" or "altitude"
    imu_id: int = 0
    instrument_path: Path | None = None
    signing_key: bytes | None = None  # MAVLink 2 signing secret (32 bytes); None: unsigned
    # uORB over Zenoh instead of MAVLink: where PX4's Zenoh module (a zenoh-pico client) finds our
    # router for it, e.g. "tcp/127.0.0.1:7447"; None: MAVLink
    uorb_listen: str | None = None
    uorb_share: tuple[str, ...] = ()  # Zenoh endpoints PX4's router also dials (off by default)

    @property
    def ground_truth_hz(self) -> float:
        """PX4 SIH's ground truth (HIL_STATE_QUATERNION) is requested at this rate and published on
        px4/ground_truth, for reports only; a PX4 without SIH does not send it (0: not requested)."""
        return next((hz for mid, _n, hz in self.streams if mid == mav.MSG_HIL_STATE_QUATERNION), 0.0)


@dataclass
class StreamRates:
    """Rates requested of PX4 with MAV_CMD_SET_MESSAGE_INTERVAL, Hz (0: PX4's own default)."""

    imu_hz: float = 250.0  # HIGHRES_IMU
    local_position_hz: float = 50.0  # LOCAL_POSITION_NED
    attitude_hz: float = 50.0  # ATTITUDE and ATTITUDE_QUATERNION
    sys_status_hz: float = 5.0  # EXTENDED_SYS_STATE and SYS_STATUS
    altitude_hz: float = 20.0  # ALTITUDE (baro fallback)
    gps_hz: float = 10.0  # GPS_RAW_INT
    ground_truth_hz: float = 50.0  # HIL_STATE_QUATERNION (PX4 SIH's ground truth, reports only)

    def streams(self) -> list[tuple[int, str, float]]:
        return [
            (mav.MSG_HIGHRES_IMU, "HIGHRES_IMU", self.imu_hz),
            (mav.MSG_LOCAL_POSITION_NED, "LOCAL_POSITION_NED", self.local_position_hz),
            (mav.MSG_ATTITUDE_QUATERNION, "ATTITUDE_QUATERNION", self.attitude_hz),
            (mav.MSG_ATTITUDE, "ATTITUDE", self.attitude_hz),
            (mav.MSG_EXTENDED_SYS_STATE, "EXTENDED_SYS_STATE", self.sys_status_hz),
            (mav.MSG_SYS_STATUS, "SYS_STATUS", self.sys_status_hz),
            (mav.MSG_ALTITUDE, "ALTITUDE", self.altitude_hz),
            (mav.MSG_GPS_RAW_INT, "GPS_RAW_INT", self.gps_hz),
            (mav.MSG_HIL_STATE_QUATERNION, "HIL_STATE_QUATERNION", self.ground_truth_hz),
        ]


# Every flag's default is its dataclass's (the bridge's needs a runtime and a link to exist).
_BRIDGE = {f.name: f.default for f in fields(BridgeConfig) if f.default is not MISSING}
_GATE = GateConfig()
_RATES = StreamRates()


# --- command line ---------------------------------------------------------------------------


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Show defaults, except the meaningless ones (None, False)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        if action.default in (None, False) or action.default is argparse.SUPPRESS:
            return action.help or ""
        return super()._get_help_string(action)



def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="flightstack px4_bridge",
        description=(
            "PX4 MAVLink <-> Zenoh bridge with the setpoint safety gate. Talks to PX4 SITL over UDP "
            f"(default {DEFAULT_MAVLINK}, the SITL API link), or to a flight controller on serial "
            "or TCP; publishes the vehicle's streams on uav/<vehicle>/..., forwards checked setpoints "
            "and answers vehicle commands (arm, disarm, set_mode, land, get/set_param)."
        ),
        formatter_class=_HelpFormatter,
    )
    B, G, R = _BRIDGE, _GATE, _RATES  # the defaults, short
    link = p.add_argument_group("MAVLink link")
    link.add_argument("--mavlink", default=None, metavar="URL",
                      help=f"connection string: udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, "
                           f"serial:DEVICE[:BAUD] (default {DEFAULT_MAVLINK})")
    link.add_argument("--serial", metavar="DEVICE[:BAUD]", help="shortcut for --mavlink serial:DEVICE[:BAUD], "
                                                                "e.g. /dev/ttyACM0:921600")
    link.add_argument("--tcp", metavar="HOST:PORT", help="shortcut for --mavlink tcp:HOST:PORT")
    link.add_argument("--baud", type=int, default=921600, help="serial baud rate when the device has none")
    link.add_argument("--uorb", metavar="LOCATOR", default=None,
                      help="talk to PX4 over its Zenoh module (uORB topics, CDR) instead of MAVLink: listen at "
                           "LOCATOR (e.g. tcp/127.0.0.1:7447) as the router PX4 connects to; PX4's traffic stays "
                           "on that session, off the stack's mesh. Empty: MAVLink")
    link.add_argument("--uorb-share", metavar="ENDPOINT", action="append", default=[],
                      help="with --uorb: PX4's router also connects to this Zenoh endpoint (e.g. tcp/HOST:7447 of a "
                           "ROS 2 zenohd), sharing PX4's uORB topics with it (repeatable; default: shared with none)")
    link.add_argument("--mavlink-signing-key", metavar="FILE",
                      help="MAVLink 2 signing: sign everything sent and accept only messages signed with this "
                           "secret (FILE holds 64 hex digits or a passphrase, hashed with SHA-256 as MAVProxy and "
                           "QGroundControl do); for autopilots that sign. Default: unsigned (PX4 v1.17 SITL)")
    link.add_argument("--heartbeat-type", choices=("gcs", "onboard"), default=B["heartbeat_type"],
                      help="type of our own 1 Hz HEARTBEAT; PX4 sends STATUSTEXT (the reasons) only to GCS links")
    link.add_argument("--source-system", type=int, default=B["source_system"], help="our MAVLink system id")
    link.add_argument("--source-component", type=int, default=None,
                      help="our MAVLink component id (default 190 for gcs, 191 for onboard)")
    link.add_argument("--target-system", type=int, default=None,
                      help="PX4's system id (default: learnt from the first PX4 heartbeat)")
    link.add_argument("--target-component", type=int, default=B["target_component"], help="PX4's component id")
    link.add_argument("--link-timeout-s", type=float, default=B["link_timeout_s"],
                      help="link lost after this long without heartbeat")
    link.add_argument("--gcs-forward", metavar="URL", default=None,
                      help="forward the raw MAVLink stream both ways to a ground station, e.g. "
                           "udpout:127.0.0.1:14550 (setpoint messages from the GCS are dropped)")
    streams = p.add_argument_group("stream rates (MAV_CMD_SET_MESSAGE_INTERVAL, requested at link up and reconnect)")
    streams.add_argument("--imu-rate-hz", type=float, default=R.imu_hz, help="HIGHRES_IMU")
    streams.add_argument("--local-position-rate-hz", type=float, default=R.local_position_hz, help="LOCAL_POSITION_NED")
    streams.add_argument("--attitude-rate-hz", type=float, default=R.attitude_hz,
                      help="ATTITUDE and ATTITUDE_QUATERNION")
    streams.add_argument("--sys-status-rate-hz", type=float, default=R.sys_status_hz,
                      help="EXTENDED_SYS_STATE and SYS_STATUS")
    streams.add_argument("--altitude-rate-hz", type=float, default=R.altitude_hz, help="ALTITUDE (baro fallback)")
    streams.add_argument("--gps-rate-hz", type=float, default=R.gps_hz, help="GPS_RAW_INT (the receiver's fix)")
    streams.add_argument("--ground-truth-rate-hz", type=float, default=R.ground_truth_hz,
                         help="HIL_STATE_QUATERNION, PX4 SIH's ground truth, published on px4/ground_truth for "
                              "reports only (0: not requested)")
    streams.add_argument("--no-stream-requests", action="store_true", help="leave PX4's stream rates alone")
    data = p.add_argument_group("vehicle data")
    data.add_argument("--baro-source", choices=("auto", "highres_imu", "altitude"), default=B["baro_source"],
                      help="barometer: HIGHRES_IMU.pressure_alt, ALTITUDE.altitude_monotonic, or auto (the "
                           "first, falling back to ALTITUDE when HIGHRES_IMU carries none)")
    data.add_argument("--imu-id", type=int, default=B["imu_id"], help="HIGHRES_IMU id to publish")
    data.add_argument("--status-rate-hz", type=float, default=B["status_rate_hz"],
                      help="VehicleStatus rate (plus on change)")
    data.add_argument("--timesync-period-s", type=float, default=B["timesync_period_s"],
                      help="TIMESYNC request period (0: off)")
    gate = p.add_argument_group("setpoint safety gate")
    gate.add_argument("--setpoint-deadline-ms", type=float, default=G.deadline_s * 1000,
                      help="setpoints older than this (host clock) are never sent")
    gate.add_argument("--setpoint-future-skew-ms", type=float, default=G.future_skew_s * 1000,
                      help="setpoints stamped further ahead of our clock are rejected")
    gate.add_argument("--quaternion-tolerance", type=float, default=G.quaternion_tolerance,
                      help="|1-|q|| (unitless) up to this is normalised and sent, beyond it rejected")
    gate.add_argument("--max-body-rate-rad-s", type=float, default=G.max_body_rate_rad_s,
                      help="a body-rate setpoint component above this, rad/s, is rejected")
    gate.add_argument("--max-speed-m-s", type=float, default=G.max_speed_m_s,
                      help="a velocity setpoint component above this, m/s, is rejected")
    gate.add_argument("--setpoint-handover-ms", type=float, default=G.handover_s * 1000,
                      help="another setpoint source may take the vehicle once the holder has had nothing "
                           "forwarded for this long")
    cmd = p.add_argument_group("vehicle commands")
    cmd.add_argument("--command-attempts", type=int, default=B["command_attempts"],
                     help="number of sends of a command (1..10) before it times out")
    cmd.add_argument("--no-confirm-heartbeat", action="store_true",
                     help="do not confirm accepted arm/mode/land commands in the next HEARTBEAT")
    dev = p.add_argument_group("instrumentation")
    dev.add_argument("--instrument-latency", metavar="FILE", default=None,
                     help="record datagram-arrival -> Zenoh-published latency per message (kernel receive "
                          "timestamps) and write a JSON summary to FILE at exit (for bench/bench_bridge.py)")
    add_runtime_args(p)
    return p


def config_from_args(args: argparse.Namespace, env: dict[str, str] | None = None) -> BridgeConfig:
    """Resolve and check the flags (ConfigError names the bad one)."""
    given = [x for x in (args.mavlink, args.serial and f"serial:{args.serial}", args.tcp and f"tcp:{args.tcp}") if x]
    if len(given) > 1:
        raise ConfigError("give only one of --mavlink, --serial, --tcp")
    try:
        ep = parse_connection(given[0] if given else DEFAULT_MAVLINK, baud=args.baud)
        gcs = parse_connection(args.gcs_forward) if args.gcs_forward else None
    except ValueError as exc:
        raise ConfigError(f"MAVLink connection: {exc}") from None
    if gcs is not None and gcs.kind == "serial":
        raise ConfigError("--gcs-forward must be a UDP or TCP endpoint")
    for name in ("imu_rate_hz", "local_position_rate_hz", "attitude_rate_hz", "sys_status_rate_hz",
                 "altitude_rate_hz", "gps_rate_hz", "ground_truth_rate_hz"):
        v = getattr(args, name)
        if not (math.isfinite(v) and 0 <= v <= 2000):
            raise ConfigError(f"--{name.replace('_', '-')} {v} must be within 0..2000 Hz")
    checks = {
        "link_timeout_s": (0.5, 60), "status_rate_hz": (0.2, 100), "timesync_period_s": (0, 60),
        "setpoint_deadline_ms": (1, 5000), "setpoint_future_skew_ms": (0, 5000), "quaternion_tolerance": (0, 0.5),
        "max_body_rate_rad_s": (0.1, 100), "max_speed_m_s": (0.1, 500), "setpoint_handover_ms": (0, 60_000),
    }
    for name, (lo, hi) in checks.items():
        v = getattr(args, name)
        if not (math.isfinite(v) and lo <= v <= hi):
            raise ConfigError(f"--{name.replace('_', '-')} {v} must be within {lo}..{hi}")
    for name in ("source_system", "target_component"):
        if not 1 <= getattr(args, name) <= 255:
            raise ConfigError(f"--{name.replace('_', '-')} must be within 1..255")
    if args.target_system is not None and not 1 <= args.target_system <= 255:
        raise ConfigError("--target-system must be within 1..255")
    if not 1 <= args.command_attempts <= 10:
        raise ConfigError("--command-attempts must be within 1..10")
    comp = args.source_component
    if comp is None:
        comp = mav.MAV_COMP_ID_MISSIONPLANNER if args.heartbeat_type == "gcs" else mav.MAV_COMP_ID_ONBOARD_COMPUTER
    if not 1 <= comp <= 255:
        raise ConfigError("--source-component must be within 1..255")
    runtime = build_config(SERVICE, args, env=env)
    return BridgeConfig(
        runtime=runtime, mavlink=ep, heartbeat_type=args.heartbeat_type, source_system=args.source_system,
        source_component=comp, target_system=args.target_system, target_component=args.target_component,
        link_timeout_s=args.link_timeout_s,
        streams=StreamRates(args.imu_rate_hz, args.local_position_rate_hz, args.attitude_rate_hz,
                            args.sys_status_rate_hz, args.altitude_rate_hz, args.gps_rate_hz,
                            args.ground_truth_rate_hz).streams(),
        request_streams=not args.no_stream_requests, timesync_period_s=args.timesync_period_s,
        status_rate_hz=args.status_rate_hz,
        gate=GateConfig(deadline_s=args.setpoint_deadline_ms / 1000, future_skew_s=args.setpoint_future_skew_ms / 1000,
                        quaternion_tolerance=args.quaternion_tolerance, max_body_rate_rad_s=args.max_body_rate_rad_s,
                        max_speed_m_s=args.max_speed_m_s, handover_s=args.setpoint_handover_ms / 1000),
        command_attempts=args.command_attempts, confirm_heartbeat=not args.no_confirm_heartbeat, gcs_forward=gcs,
        baro_source=args.baro_source, imu_id=args.imu_id,
        instrument_path=Path(args.instrument_latency) if args.instrument_latency else None,
        signing_key=_signing_key(args.mavlink_signing_key), uorb_listen=_uorb_locator(args.uorb),
        uorb_share=_uorb_share(args.uorb, args.uorb_share),
    )


def _uorb_locator(value: str | None, flag: str = "--uorb") -> str | None:
    if not value:
        return None
    proto, sep, addr = value.partition("/")
    host, colon, port = addr.rpartition(":")
    if not sep or proto not in ("tcp", "udp") or not colon or not host or not port.isdigit() \
            or not 1 <= int(port) <= 65535:
        raise ConfigError(f"{flag} {value!r}: expected a Zenoh locator tcp/HOST:PORT, e.g. tcp/127.0.0.1:7447")
    return value


def _uorb_share(uorb: str | None, share: list[str]) -> tuple[str, ...]:
    if share and not uorb:
        raise ConfigError("--uorb-share needs --uorb (it shares PX4's uORB router)")
    for ep in share:
        _uorb_locator(ep, "--uorb-share")
    return tuple(share)


def _signing_key(path: str | None) -> bytes | None:
    if path is None:
        return None
    try:
        return mav.load_signing_key(path)
    except mav.SigningKeyError as exc:
        raise ConfigError(f"--mavlink-signing-key: {exc}") from None
