"""px4_bridge: the only process that talks to the autopilot.

PX4 MAVLink (SITL over UDP, a flight controller on serial or TCP) to and from the Zenoh keys of
one vehicle:

- vehicle -> Zenoh: IMU (HIGHRES_IMU), barometric altitude, PX4's local position and attitude,
  vehicle status (link, armed, mode by name, landed state, failsafe, rates, gaps, setpoint
  statistics), status texts (chunks joined) and command acks; each with PX4's sample time
  (``t_us``) and the host receive time (``rx_us``);
- Zenoh -> vehicle: attitude and position setpoints through the safety gate (gate.py), each sent
  at most once and never repeated; vehicle commands (arm, disarm, set_mode, land, get/set_param)
  through a queryable that answers with PX4's final verdict and its reason texts.

Threads: the MAVLink receive loop (parse and publish straight from it), a 50 Hz tick (own
heartbeat, TIMESYNC, link timeout, status), the stream-rate requester, query workers, and the
ground-station forwarder when enabled. The pure parts live in modes, convert, gate, statustext,
commands and link.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from schemas import keys
from schemas.codec import DecodeError, decode
from schemas.messages import (
    AttitudeSetpoint,
    CommandAck,
    LinkStats,
    PositionSetpoint,
    StatusText,
    VehicleCommandRequest,
    VehicleCommandResult,
)
from services import px4_mavlink as mav
from services.px4_bridge import commands, convert
from services.px4_bridge.gate import GateConfig, SetpointGate, attitude_target_fields, position_target_fields
from services.px4_bridge.link import LinkMonitor, RateMeter, SeqTracker, TimesyncEstimator
from services.px4_bridge.statustext import StatusTextJoiner
from services.px4_bridge.transport import Endpoint, Transport, open_transport, parse_connection
from services.runtime import (
    ConfigError,
    RateLimitedLog,
    RuntimeConfig,
    Service,
    add_runtime_args,
    build_config,
    mono_s,
    now_us,
)

SERVICE = "px4_bridge"
DEFAULT_MAVLINK = "udpin:127.0.0.1:14540"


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
    status_rate_hz: float = 5.0
    gate: GateConfig = field(default_factory=GateConfig)
    command_attempts: int = 3
    confirm_heartbeat: bool = True
    gcs_forward: Endpoint | None = None
    baro_source: str = "auto"  # "auto", "highres_imu" or "altitude"
    imu_id: int = 0
    instrument_path: Path | None = None

    @property
    def ground_truth_hz(self) -> float:
        """PX4 SIH's ground truth (HIL_STATE_QUATERNION) is requested at this rate and published on
        px4/ground_truth, for reports only; a PX4 without SIH does not send it (0: not requested)."""
        return next((hz for mid, _n, hz in self.streams if mid == mav.MSG_HIL_STATE_QUATERNION), 0.0)


def default_streams(imu_hz: float = 250.0, local_position_hz: float = 50.0, attitude_hz: float = 50.0,
                    sys_status_hz: float = 5.0, altitude_hz: float = 20.0, gps_hz: float = 10.0,
                    ground_truth_hz: float = 50.0) -> list[tuple[int, str, float]]:
    return [
        (mav.MSG_HIGHRES_IMU, "HIGHRES_IMU", imu_hz),
        (mav.MSG_LOCAL_POSITION_NED, "LOCAL_POSITION_NED", local_position_hz),
        (mav.MSG_ATTITUDE_QUATERNION, "ATTITUDE_QUATERNION", attitude_hz),
        (mav.MSG_ATTITUDE, "ATTITUDE", attitude_hz),
        (mav.MSG_EXTENDED_SYS_STATE, "EXTENDED_SYS_STATE", sys_status_hz),
        (mav.MSG_SYS_STATUS, "SYS_STATUS", sys_status_hz),
        (mav.MSG_ALTITUDE, "ALTITUDE", altitude_hz),
        (mav.MSG_GPS_RAW_INT, "GPS_RAW_INT", gps_hz),
        (mav.MSG_HIL_STATE_QUATERNION, "HIL_STATE_QUATERNION", ground_truth_hz),
    ]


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
            "(default udpin:127.0.0.1:14540, the SITL API link), or to a flight controller on serial "
            "or TCP; publishes the vehicle's streams on uav/<vehicle>/..., forwards checked setpoints "
            "and answers vehicle commands (arm, disarm, set_mode, land, get/set_param)."
        ),
        formatter_class=_HelpFormatter,
    )
    link = p.add_argument_group("MAVLink link")
    link.add_argument("--mavlink", default=None, metavar="URL",
                      help=f"connection string: udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, "
                           f"serial:DEVICE[:BAUD] (default {DEFAULT_MAVLINK})")
    link.add_argument("--serial", metavar="DEVICE[:BAUD]", help="shortcut for --mavlink serial:DEVICE[:BAUD], "
                                                                "e.g. /dev/ttyACM0:921600")
    link.add_argument("--tcp", metavar="HOST:PORT", help="shortcut for --mavlink tcp:HOST:PORT")
    link.add_argument("--baud", type=int, default=921600, help="serial baud rate when the device has none")
    link.add_argument("--heartbeat-type", choices=("gcs", "onboard"), default="gcs",
                      help="type of our own 1 Hz HEARTBEAT; PX4 sends STATUSTEXT (the reasons) only to GCS links")
    link.add_argument("--source-system", type=int, default=245, help="our MAVLink system id")
    link.add_argument("--source-component", type=int, default=None,
                      help="our MAVLink component id (default 190 for gcs, 191 for onboard)")
    link.add_argument("--target-system", type=int, default=None,
                      help="PX4's system id (default: learnt from the first PX4 heartbeat)")
    link.add_argument("--target-component", type=int, default=1, help="PX4's component id")
    link.add_argument("--link-timeout-s", type=float, default=3.0, help="link lost after this long without heartbeat")
    link.add_argument("--gcs-forward", metavar="URL", default=None,
                      help="forward the raw MAVLink stream both ways to a ground station, e.g. "
                           "udpout:127.0.0.1:14550 (setpoint messages from the GCS are dropped)")
    streams = p.add_argument_group("stream rates (MAV_CMD_SET_MESSAGE_INTERVAL, requested at link up and reconnect)")
    streams.add_argument("--imu-rate-hz", type=float, default=250.0, help="HIGHRES_IMU")
    streams.add_argument("--local-position-rate-hz", type=float, default=50.0, help="LOCAL_POSITION_NED")
    streams.add_argument("--attitude-rate-hz", type=float, default=50.0, help="ATTITUDE and ATTITUDE_QUATERNION")
    streams.add_argument("--sys-status-rate-hz", type=float, default=5.0, help="EXTENDED_SYS_STATE and SYS_STATUS")
    streams.add_argument("--altitude-rate-hz", type=float, default=20.0, help="ALTITUDE (baro fallback)")
    streams.add_argument("--gps-rate-hz", type=float, default=10.0, help="GPS_RAW_INT (the receiver's fix)")
    streams.add_argument("--ground-truth-rate-hz", type=float, default=50.0,
                         help="HIL_STATE_QUATERNION, PX4 SIH's ground truth, published on px4/ground_truth for "
                              "reports only (0: not requested)")
    streams.add_argument("--no-stream-requests", action="store_true", help="leave PX4's stream rates alone")
    data = p.add_argument_group("vehicle data")
    data.add_argument("--baro-source", choices=("auto", "highres_imu", "altitude"), default="auto",
                      help="barometer: HIGHRES_IMU.pressure_alt, ALTITUDE.altitude_monotonic, or auto (the "
                           "first, falling back to ALTITUDE when HIGHRES_IMU carries none)")
    data.add_argument("--imu-id", type=int, default=0, help="HIGHRES_IMU id to publish")
    data.add_argument("--status-rate-hz", type=float, default=5.0, help="VehicleStatus rate (plus on change)")
    data.add_argument("--timesync-period-s", type=float, default=1.0, help="TIMESYNC request period (0: off)")
    gate = p.add_argument_group("setpoint safety gate")
    gate.add_argument("--setpoint-deadline-ms", type=float, default=100.0,
                      help="setpoints older than this (host clock) are never sent")
    gate.add_argument("--setpoint-future-skew-ms", type=float, default=20.0,
                      help="setpoints stamped further ahead of our clock are rejected")
    gate.add_argument("--quaternion-tolerance", type=float, default=1e-3,
                      help="|1-|q|| up to this is normalised and sent, beyond it rejected")
    gate.add_argument("--max-body-rate-rad-s", type=float, default=20.0)
    gate.add_argument("--max-speed-m-s", type=float, default=50.0)
    cmd = p.add_argument_group("vehicle commands")
    cmd.add_argument("--command-attempts", type=int, default=3, help="sends of a command before it times out")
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
        "max_body_rate_rad_s": (0.1, 100), "max_speed_m_s": (0.1, 500),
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
        streams=default_streams(args.imu_rate_hz, args.local_position_rate_hz, args.attitude_rate_hz,
                                args.sys_status_rate_hz, args.altitude_rate_hz, args.gps_rate_hz,
                                args.ground_truth_rate_hz),
        request_streams=not args.no_stream_requests, timesync_period_s=args.timesync_period_s,
        status_rate_hz=args.status_rate_hz,
        gate=GateConfig(deadline_s=args.setpoint_deadline_ms / 1000, future_skew_s=args.setpoint_future_skew_ms / 1000,
                        quaternion_tolerance=args.quaternion_tolerance, max_body_rate_rad_s=args.max_body_rate_rad_s,
                        max_speed_m_s=args.max_speed_m_s),
        command_attempts=args.command_attempts, confirm_heartbeat=not args.no_confirm_heartbeat, gcs_forward=gcs,
        baro_source=args.baro_source, imu_id=args.imu_id,
        instrument_path=Path(args.instrument_latency) if args.instrument_latency else None,
    )


# --- the bridge -----------------------------------------------------------------------------


class _Instrument:
    """Latency samples: kernel datagram arrival (or recv return) -> Zenoh put returned."""

    def __init__(self, path: Path, cap: int = 400_000) -> None:
        self.path = path
        self.cap = cap
        self.kernel_to_pub_ns: dict[str, list[int]] = {}
        self.recv_to_pub_ns: dict[str, list[int]] = {}
        self.parse_ns: list[int] = []
        self.n = 0

    def record(self, name: str, kernel_ns: int, recv_perf_ns: int) -> None:
        if self.n >= self.cap:
            return
        self.n += 1
        wall = time.time_ns()
        perf = time.perf_counter_ns()
        if kernel_ns:
            self.kernel_to_pub_ns.setdefault(name, []).append(wall - kernel_ns)
        self.recv_to_pub_ns.setdefault(name, []).append(perf - recv_perf_ns)

    def write(self) -> None:
        doc = {"kernel_to_published_ns": self.kernel_to_pub_ns, "recv_to_published_ns": self.recv_to_pub_ns,
               "parse_buffer_ns": self.parse_ns}
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.path.write_text(json.dumps(doc))


class Bridge:
    def __init__(self, conf: BridgeConfig, svc: Service, transport: Transport | None = None) -> None:
        self.conf = conf
        self.svc = svc
        self.log = svc.log
        self.transport = transport or open_transport(conf.mavlink, kernel_timestamps=conf.instrument_path is not None)
        self.gcs: Transport | None = open_transport(conf.gcs_forward) if conf.gcs_forward else None
        self._parser = mav.MAVLink(None, conf.source_system, conf.source_component)
        self._parser.robust_parsing = True
        self._enc = mav.MAVLink(None, conf.source_system, conf.source_component)
        self._tx_lock = threading.Lock()
        self._status_lock = threading.Lock()
        self._ts_lock = threading.Lock()
        self._sp_lock = threading.Lock()
        self._tx_cond = threading.Condition()
        self._active: set[commands.Transaction] = set()
        self._cmd_locks: dict[object, threading.Lock] = {}
        self._cmd_locks_lock = threading.Lock()
        self._cmd_holders: dict[object, str] = {}  # lock key -> what is running under it (for "busy")
        self._stream_event = threading.Event()
        self._rejection_log = RateLimitedLog(self.log, burst=5, every=200)

        self.target_system = conf.target_system
        self.vehicle = convert.VehicleState()
        self.link = LinkMonitor(conf.link_timeout_s)
        self.seq = SeqTracker()
        self.rates = RateMeter()
        self.timesync = TimesyncEstimator()
        self.joiner = StatusTextJoiner()
        self.gate = SetpointGate(conf.gate)
        imu_hz = next((hz for mid, _n, hz in conf.streams if mid == mav.MSG_HIGHRES_IMU), 0.0) or 250.0
        self.imu = convert.ImuConverter(nominal_dt_s=1.0 / imu_hz, imu_id=conf.imu_id)
        self.baro = convert.BaroConverter()
        self.truth = convert.TruthConverter()
        self.param_types: dict[str, int] = {}
        self.instrument = _Instrument(conf.instrument_path) if conf.instrument_path else None

        self.pub_imu = svc.publisher(keys.IMU)
        self.pub_baro = svc.publisher(keys.BARO)
        self.pub_local = svc.publisher(keys.LOCAL_POSITION)
        self.pub_att = svc.publisher(keys.ATTITUDE)
        self.pub_gps = svc.publisher(keys.GPS)
        self.pub_truth = svc.publisher(keys.PX4_GROUND_TRUTH)
        self.pub_status = svc.publisher(keys.VEHICLE_STATUS)
        self.pub_text = svc.publisher(keys.STATUSTEXT)
        self.pub_ack = svc.publisher(keys.COMMAND_ACK)

        self.stats = {
            "rx_datagrams": 0, "rx_messages": 0, "parse_errors": 0, "unknown_messages": 0, "other_systems": 0,
            "other_components": 0, "gcs_forwarded_out": 0, "gcs_forwarded_in": 0, "gcs_setpoints_dropped": 0,
            "gcs_parse_errors": 0, "stream_requests_ok": 0, "stream_requests_failed": 0, "setpoint_send_errors": 0,
            "commands": 0, "commands_ok": 0, "commands_busy": 0, "commands_expired": 0, "commands_unauthorised": 0,
            "handler_errors": 0,
            "loop_errors": 0, "undecoded_messages": 0, "truth_published": 0, "gps_published": 0,
            "baro_recalibrations": 0,
        }  # every key created here: other threads iterate this dict, so no thread may add one later
        self._last_hb_rx_us = 0
        self._last_px4_us = 0
        self._last_px4_mono = 0.0
        self._last_highres_baro = -1e9
        self._last_attq = -1e9
        self._odom_reset_counter = 0
        self._kernel_ns = 0
        self._recv_perf_ns = 0
        self._transport_warned: tuple[str, float] = ("", 0.0)
        self._threads: list[threading.Thread] = []
        self._error_counts: dict[object, int] = {}

        self._handlers = {
            mav.MSG_HEARTBEAT: self._on_heartbeat,
            mav.MSG_HIGHRES_IMU: self._on_highres_imu,
            mav.MSG_LOCAL_POSITION_NED: self._on_local_position,
            mav.MSG_ATTITUDE_QUATERNION: self._on_attitude_quaternion,
            mav.MSG_ATTITUDE: self._on_attitude,
            mav.MSG_ALTITUDE: self._on_altitude,
            mav.MSG_EXTENDED_SYS_STATE: self._on_extended_sys_state,
            mav.MSG_SYS_STATUS: self._on_sys_status,
            mav.MSG_STATUSTEXT: self._on_statustext,
            mav.MSG_COMMAND_ACK: self._on_command_ack,
            mav.MSG_PARAM_VALUE: self._on_param_value,
            mav.MSG_TIMESYNC: self._on_timesync,
            mav.MSG_ODOMETRY: self._on_odometry,
            mav.MSG_GPS_RAW_INT: self._on_gps_raw_int,
            mav.MSG_HIL_STATE_QUATERNION: self._on_hil_state_quaternion,
        }

    # --- lifecycle ----------------------------------------------------------------------

    def start(self) -> None:
        svc = self.svc
        svc.set_state("degraded", f"waiting for a PX4 heartbeat on {self.conf.mavlink}")
        svc.subscribe_raw(svc.key(keys.ATTITUDE_SETPOINT), self._on_attitude_setpoint)
        svc.subscribe_raw(svc.key(keys.POSITION_SETPOINT), self._on_position_setpoint)
        svc.queryable(keys.VEHICLE_COMMAND, lambda r: self.handle_command(r, commands.CONTROLLER_KEY), workers=2)
        svc.queryable(keys.OPERATOR_COMMAND, lambda r: self.handle_command(r, commands.OPERATOR_KEY))
        self._threads = [svc.spawn(self._rx_loop, "mavlink-rx"), svc.spawn(self._tick_loop, "tick"),
                         svc.spawn(self._stream_loop, "streams")]
        if self.gcs is not None:
            self._threads.append(svc.spawn(self._gcs_loop, "gcs-forward"))
        svc.on_stop(self._on_stop)
        self.log.info("bridge up", extra={"fields": {
            "mavlink": str(self.conf.mavlink), "heartbeat_type": self.conf.heartbeat_type,
            "sysid": self.conf.source_system, "compid": self.conf.source_component,
            "target_system": self.target_system or "auto", "gcs_forward": str(self.conf.gcs_forward or "off")}})

    def _on_stop(self, join_timeout_s: float = 3.0) -> None:
        """Shutdown in a fixed order (the runtime has set the stop flag before calling this): join our
        threads (each leaves its loop within one receive/tick timeout, a TCP connect attempt at
        most), let command transactions still running on the query workers give up (they see the
        flag within 20 ms), then close the transports. Nothing uses a transport after it closed;
        a thread that does not leave in time is named in the log (the transports then fail its
        I/O cleanly: they are thread safe)."""
        t_end = mono_s() + join_timeout_s
        for t in self._threads:
            t.join(max(0.0, t_end - mono_s()))
        stuck = [t.name for t in self._threads if t.is_alive()]
        with self._tx_cond:
            self._tx_cond.notify_all()
            self._tx_cond.wait_for(lambda: not self._active, timeout=max(0.0, t_end - mono_s()))
            busy = len(self._active)
        if stuck or busy:
            self.log.warning("closing the MAVLink link with work still running",
                             extra={"fields": {"threads": ",".join(stuck), "commands": busy}})
        if self.instrument is not None:
            try:
                self.instrument.write()
            except OSError as exc:
                self.log.error("could not write %s: %s", self.instrument.path, exc)
        self.transport.close()
        if self.gcs is not None:
            self.gcs.close()

    # --- transmit -----------------------------------------------------------------------

    def _send_msg(self, msg) -> bool:
        with self._tx_lock:
            buf = msg.pack(self._enc)
            self._enc.seq = (self._enc.seq + 1) & 0xFF
            return self.transport.send(buf)

    def _send_packed(self, packer) -> bool:
        with self._tx_lock:
            buf = packer(self._enc)
            self._enc.seq = (self._enc.seq + 1) & 0xFF
            return self.transport.send(buf)

    def _tgt(self) -> tuple[int, int]:
        return self.target_system or 0, self.conf.target_component

    def _transmit(self, s: commands.Send) -> None:
        ts, tc = self._tgt()
        m = mav.mavlink
        if s.kind == "command_long":
            p = s.params
            self._send_msg(m.MAVLink_command_long_message(ts, tc, s.command, s.confirmation, *p))
        elif s.kind == "param_request_read":
            self._send_msg(m.MAVLink_param_request_read_message(ts, tc, mav.param_id_bytes(s.param_name), -1))
        elif s.kind == "param_set":
            self._send_packed(lambda enc: mav.pack_param_set(enc, ts, tc, s.param_name, s.param_raw, s.param_type))
        elif s.kind == "request_heartbeat":
            self._send_msg(m.MAVLink_command_long_message(ts, tc, mav.MAV_CMD_REQUEST_MESSAGE, 0,
                                                          float(mav.MSG_HEARTBEAT), 0, 0, 0, 0, 0, 0))

    def _send_heartbeat(self) -> None:
        t = mav.MAV_TYPE_GCS if self.conf.heartbeat_type == "gcs" else mav.MAV_TYPE_ONBOARD_CONTROLLER
        self._send_msg(mav.mavlink.MAVLink_heartbeat_message(t, mav.MAV_AUTOPILOT_INVALID, 0, 0,
                                                             mav.MAV_STATE_ACTIVE, 3))

    # --- receive ------------------------------------------------------------------------

    def _rx_loop(self) -> None:
        tr = self.transport
        while not self.svc.stopping:
            try:
                data, kns = tr.recv(0.05)
                if data is None:
                    self._poll_texts(mono_s())
                else:
                    self.handle_datagram(data, kns)
            except Exception as exc:  # a bug must not stop the bridge: count, log (rate-limited), go on
                self._loop_error("mavlink-rx", exc)
                self.svc.wait(0.01)  # no busy loop should it repeat

    def _loop_error(self, where: str, exc: BaseException) -> None:
        self.stats["loop_errors"] += 1
        self._log_error(where, "%s loop: %s: %s (continuing)", where, type(exc).__name__, exc)

    def _log_error(self, kind: object, msg: str, *args: object) -> None:
        """Log an unexpected error with its traceback: the first 3 of a kind, then every 100th."""
        n = self._error_counts.get(kind, 0) + 1
        self._error_counts[kind] = n
        if n <= 3 or n % 100 == 0:
            self.log.error(msg + " (occurrence %d)", *args, n, exc_info=True)

    def handle_datagram(self, data: bytes, kns: int = 0) -> None:
        """One datagram (or stream chunk) from the autopilot: forward, parse, dispatch."""
        stats = self.stats
        instr = self.instrument
        perf = time.perf_counter_ns
        now = mono_s()
        self._recv_perf_ns = p0 = perf()
        self._kernel_ns = kns
        rx_us = time.time_ns() // 1000
        stats["rx_datagrams"] += 1
        if self.gcs is not None and self.gcs.send(data):
            stats["gcs_forwarded_out"] += 1
        try:
            msgs = self._parser.parse_buffer(data)
        except Exception:  # robust_parsing makes this rare; never let a byte kill the loop
            stats["parse_errors"] += 1
            self._parser.buf = bytearray()
            self._parser.buf_index = 0
            return
        if instr is not None and len(instr.parse_ns) < instr.cap:
            instr.parse_ns.append(perf() - p0)
        if msgs:
            for m in msgs:
                try:
                    self._dispatch(m, rx_us, now)
                except Exception:
                    stats["handler_errors"] += 1
                    self._log_error(("handler", m.get_type()), "handling %s failed", m.get_type())
        if self.joiner.pending:
            self._poll_texts(now)

    def _dispatch(self, m, rx_us: int, now: float) -> None:
        hdr = m._header
        mid = hdr.msgId
        stats = self.stats
        if mid < 0:
            if mid == mav.mavlink.MAVLINK_MSG_ID_BAD_DATA:
                stats["parse_errors"] += 1
                return
            stats["unknown_messages"] += 1
            # a message of PX4's dialect that common.xml lacks: it still spent a sequence number,
            # and skipping it would count a false gap for every one (about 2.5/s from PX4 SITL)
            raw = mav.raw_header(m.get_msgbuf())
            if raw is not None and raw[1] == self.target_system:
                stats["undecoded_messages"] += 1
                self.seq.update((raw[1], raw[2]), raw[0])
            return
        sysid = hdr.srcSystem
        ts = self.target_system
        if ts is None:
            if (mid == mav.MSG_HEARTBEAT and hdr.srcComponent == self.conf.target_component
                    and m.autopilot != mav.MAV_AUTOPILOT_INVALID and m.type != mav.MAV_TYPE_GCS):
                self.target_system = ts = sysid
                self.log.info("autopilot found", extra={"fields": {"sysid": sysid, "autopilot": m.autopilot,
                                                                   "type": m.type}})
            else:
                stats["other_systems"] += 1
                return
        if sysid != ts:
            stats["other_systems"] += 1
            return
        src = (sysid, hdr.srcComponent)
        self.seq.update(src, hdr.seq)
        stats["rx_messages"] += 1
        self.rates.count(m._type)
        h = self._handlers.get(mid)
        if h is None:
            return
        if hdr.srcComponent != self.conf.target_component and mid != mav.MSG_STATUSTEXT:
            stats["other_components"] += 1
            return
        h(m, rx_us, now)

    def _record(self, name: str) -> None:
        self.instrument.record(name, self._kernel_ns, self._recv_perf_ns)

    def _px4_clock(self, t_us: int, now: float) -> None:
        if t_us < self._last_px4_us - 1_000_000:  # PX4's clock went back: rebooted
            self.timesync = TimesyncEstimator()
        self._last_px4_us = t_us
        self._last_px4_mono = now

    def _px4_sample_us(self, now: float) -> int:
        """PX4's clock for a message that carries no time of its own (HIL_STATE_QUATERNION,
        GPS_RAW_INT on SITL): the newest HIGHRES_IMU sample time plus the little time since it
        arrived (PX4 sends them in the same loop). Not the timesync estimate: PX4 SITL's clock runs
        slow and pauses when PX4 stalls, which a wall-clock extrapolation cannot follow."""
        if not self._last_px4_us:
            return self._px4_now_us()
        return self._last_px4_us + int(min(max(now - self._last_px4_mono, 0.0), 0.01) * 1e6)

    def _px4_now_us(self) -> int:
        est = self.timesync.px4_us(now_us())
        if est is not None:
            return est
        if self._last_px4_us:
            return self._last_px4_us + int((mono_s() - self._last_px4_mono) * 1e6)
        return 0

    # --- vehicle -> Zenoh handlers --------------------------------------------------------

    def _on_heartbeat(self, m, rx_us: int, now: float) -> None:
        event = self.link.on_heartbeat(now)
        self.transport.lock_peer()
        self._last_hb_rx_us = rx_us
        changed = self.vehicle.on_heartbeat(m.base_mode, m.custom_mode, m.system_status, m.type, m.autopilot)
        if self._active:
            with self._tx_cond:
                for tx in self._active:
                    tx.on_heartbeat(m.base_mode, m.custom_mode, now)
                self._tx_cond.notify_all()
        if event is not None:
            # announce ourselves at once (on udpin this is the first moment we can): PX4 sends its
            # reason texts only once it has heard a GCS-typed heartbeat on this link
            self._send_heartbeat()
            if event == "reconnected":
                self.seq.reset()
                self.timesync = TimesyncEstimator()
            self.log.info("link %s", "up" if event == "up" else "back (reconnected)",
                          extra={"fields": {"sysid": self.target_system, "mode": self.vehicle.nav_state_name,
                                            "armed": self.vehicle.armed, "reconnects": self.link.reconnects}})
            self.svc.set_state("running", f"PX4 sysid {self.target_system} on {self.conf.mavlink}")
            if self.conf.request_streams:
                self._stream_event.set()
            changed = True
        if changed:
            self.publish_status()

    def _on_highres_imu(self, m, rx_us: int, now: float) -> None:
        s = self.imu.convert(m, rx_us)
        if s is None:
            return
        self._px4_clock(s.t_us, now)
        self.pub_imu.put(s)
        if self.instrument is not None:
            self._record("HIGHRES_IMU")
        if self.conf.baro_source != "altitude" and m.fields_updated & mav.HIGHRES_PRESSURE_ALT:
            b = self.baro.convert(s.t_us, m.pressure_alt, rx_us)
            if b is not None:
                self._last_highres_baro = now
                self.pub_baro.put(b)

    def _on_altitude(self, m, rx_us: int, now: float) -> None:
        src = self.conf.baro_source
        if src == "highres_imu" or (src == "auto" and now - self._last_highres_baro < 1.0):
            return
        b = self.baro.convert(m.time_usec, m.altitude_monotonic, rx_us)
        if b is not None:
            self.pub_baro.put(b)

    def _on_local_position(self, m, rx_us: int, now: float) -> None:
        self.pub_local.put(convert.local_position(m, rx_us, self._odom_reset_counter))
        if self.instrument is not None:
            self._record("LOCAL_POSITION_NED")

    def _on_gps_raw_int(self, m, rx_us: int, now: float) -> None:
        g = convert.gps_sample(m, self._px4_sample_us(now), rx_us)
        if g is not None:
            self.pub_gps.put(g)
            self.stats["gps_published"] += 1

    def _on_hil_state_quaternion(self, m, rx_us: int, now: float) -> None:
        # PX4 leaves time_usec 0: stamp it with the IMU's clock (sent in the same loop as HIGHRES_IMU)
        g = self.truth.convert(m, self._px4_sample_us(now), rx_us)
        if g is not None:
            self.pub_truth.put(g)
            self.stats["truth_published"] += 1

    def _on_odometry(self, m, rx_us: int, now: float) -> None:
        self._odom_reset_counter = getattr(m, "reset_counter", 0)

    def _on_attitude_quaternion(self, m, rx_us: int, now: float) -> None:
        self._last_attq = now
        self.pub_att.put(convert.attitude_from_quaternion(m, rx_us))
        if self.instrument is not None:
            self._record("ATTITUDE_QUATERNION")

    def _on_attitude(self, m, rx_us: int, now: float) -> None:
        if now - self._last_attq > 0.5:  # only when PX4 does not stream ATTITUDE_QUATERNION
            self.pub_att.put(convert.attitude_from_euler(m, rx_us))

    def _on_extended_sys_state(self, m, rx_us: int, now: float) -> None:
        if self.vehicle.on_extended_sys_state(m.landed_state):
            self.publish_status()

    def _on_sys_status(self, m, rx_us: int, now: float) -> None:
        if self.vehicle.on_sys_status(m.battery_remaining, m.onboard_control_sensors_present,
                                      m.onboard_control_sensors_health):
            self.publish_status()

    def _on_statustext(self, m, rx_us: int, now: float) -> None:
        src = (m._header.srcSystem, m._header.srcComponent)
        for j in self.joiner.add(src, m.severity, m.text, getattr(m, "id", 0), getattr(m, "chunk_seq", 0), now):
            self._emit_text(j, rx_us, now)

    def _poll_texts(self, now: float) -> None:
        if self.joiner.pending:
            for j in self.joiner.poll(now):
                self._emit_text(j, now_us(), now)

    def _emit_text(self, j, rx_us: int, now: float) -> None:
        sev = mav.SEVERITY_NAMES.get(j.severity, str(j.severity))
        self.pub_text.put(StatusText(t_us=self._px4_now_us(), rx_us=rx_us, severity=j.severity, severity_name=sev,
                                     text=j.text))
        self.log.info("PX4: %s", j.text, extra={"fields": {"severity": sev}})
        if self._active:
            with self._tx_cond:
                for tx in self._active:
                    tx.on_statustext(j.text, now)
                self._tx_cond.notify_all()

    def _on_command_ack(self, m, rx_us: int, now: float) -> None:
        self.pub_ack.put(CommandAck(t_us=self._px4_now_us(), rx_us=rx_us, command=m.command, result=m.result,
                                    result_name=commands.result_name(m.result), progress=m.progress,
                                    result_param2=m.result_param2))
        tgt = getattr(m, "target_system", 0)
        if tgt not in (0, self.conf.source_system) or not self._active:
            return
        self._feed(lambda tx: tx.on_ack(m.command, m.result, now))

    def _on_param_value(self, m, rx_us: int, now: float) -> None:
        name = m.param_id if isinstance(m.param_id, str) else m.param_id.decode("ascii", "replace")
        name = name.split("\x00", 1)[0]
        self.param_types[name] = m.param_type
        if name.startswith("CAL_BARO") and name.endswith("_OFF"):
            # PX4 broadcasts a parameter it changes: its barometer offset calibration (its
            # auto-calibration against GPS moves pressure_alt ~0.5 m a few seconds after boot)
            self.baro.recalibrated()
            self.stats["baro_recalibrations"] += 1
            self.log.info("PX4 recalibrated its barometer (%s): altimeter reset %d", name, self.baro.reset_counter)
        if self._active:
            raw = mav.param_value_raw(m)
            self._feed(lambda tx: tx.on_param_value(name, raw, m.param_type, now))

    def _feed(self, fn) -> None:
        out = []
        with self._tx_cond:
            for tx in self._active:
                s = fn(tx)
                if s is not None:
                    out.append(s)
            self._tx_cond.notify_all()
        for s in out:
            self._transmit(s)

    def _on_timesync(self, m, rx_us: int, now: float) -> None:
        with self._ts_lock:  # the tick thread adds requests to the same estimator
            reply = self.timesync.on_timesync(m.tc1, m.ts1, time.time_ns())
        if reply is not None:
            self._send_msg(mav.mavlink.MAVLink_timesync_message(*reply))

    # --- status -------------------------------------------------------------------------

    def publish_status(self) -> None:
        now = mono_s()
        ts = self.timesync
        link = LinkStats(
            rates_hz=dict(self.rates.rates_hz), received=self.seq.received, seq_gaps=self.seq.gaps,
            parse_errors=self.stats["parse_errors"], reconnects=self.link.reconnects,
            last_heartbeat_age_s=round(self.link.heartbeat_age(now), 3),
            timesync_offset_us=(ts.offset_ns or 0) // 1000, timesync_rtt_us=(ts.rtt_ns or 0) // 1000,
        )
        with self._sp_lock:
            forwarded, rejections = self.gate.forwarded, dict(self.gate.rejections)
        msg = self.vehicle.to_status(link_up=self.link.up, sysid=self.target_system or 0, link=link,
                                     setpoints_forwarded=forwarded, setpoint_rejections=rejections)
        msg.t_us = self._px4_now_us()
        msg.rx_us = self._last_hb_rx_us
        with self._status_lock:
            self.pub_status.put(msg)

    def _update_counters(self) -> None:
        c = self.svc.counters
        for k, v in list(self.stats.items()):  # a copy: other threads write (never add) keys meanwhile
            c[k] = v
        c["link_up"] = 1.0 if self.link.up else 0.0
        c["reconnects"] = self.link.reconnects
        c["seq_gaps"] = self.seq.gaps
        c["imu_published"] = self.pub_imu.sent
        c["imu_duplicates"] = self.imu.duplicates
        c["imu_clock_jumps"] = self.imu.clock_jumps
        c["imu_gaps"] = self.imu.gaps
        with self._sp_lock:  # the gate's rejection dict grows on Zenoh's callback threads
            c["setpoints_forwarded"] = self.gate.forwarded
            c["setpoints_rejected"] = sum(self.gate.rejections.values())
            c["setpoint_clock_resets"] = self.gate.clock_resets
        tr = self.transport
        new_foreign = tr.foreign - c.get("foreign_datagrams", 0)
        if new_foreign > 0:
            self.log.warning("%d datagrams from %s dropped: the autopilot is pinned to %s (spoofed or stray traffic)",
                             new_foreign, tr.last_foreign_from, tr.pinned)
        c["foreign_datagrams"] = tr.foreign
        c["tx_sent"] = self.transport.sent
        c["tx_errors"] = self.transport.send_errors
        rtt = self.timesync.rtt_ns
        if rtt is not None:
            c["timesync_rtt_us"] = rtt // 1000
        c["timesync_steps"] = self.timesync.steps

    def _tick_loop(self) -> None:
        t = mono_s()
        self._next_hb = self._next_ts = self._next_status = self._next_rates = t
        while not self.svc.wait(0.02):
            try:
                self._tick(mono_s())
            except Exception as exc:  # a bug must not stop the heartbeat and the link watch
                self._loop_error("tick", exc)

    def _tick(self, now: float) -> None:
        conf = self.conf
        status_period = 1.0 / conf.status_rate_hz
        if now >= self._next_hb:
            self._next_hb = max(self._next_hb + conf.heartbeat_period_s, now)
            self._send_heartbeat()
        if conf.timesync_period_s > 0 and self.link.up and now >= self._next_ts:
            self._next_ts = now + conf.timesync_period_s
            with self._ts_lock:
                tc1, ts1 = self.timesync.request(time.time_ns())
            self._send_msg(mav.mavlink.MAVLink_timesync_message(tc1, ts1))
        if self.link.check(now) == "lost":
            self.transport.unpin()  # a restarted autopilot may come back from another address
            age = self.link.heartbeat_age(now)
            self.log.warning("link lost: no heartbeat from PX4 for %.1f s", age,
                             extra={"fields": {"sysid": self.target_system}})
            self.svc.set_state("degraded", f"link lost: no PX4 heartbeat for {age:.1f} s on {conf.mavlink}")
            self._next_status = now + status_period
            self.publish_status()
        if now >= self._next_rates:
            self._next_rates = now + 1.0
            self.rates.sample(now)
            self._update_counters()
            self._check_transport(now)
        if now >= self._next_status:
            self._next_status = max(self._next_status + status_period, now)
            self.publish_status()

    def _check_transport(self, now: float) -> None:
        """Say why a serial/TCP link cannot be opened (it keeps retrying by itself)."""
        tr = self.transport
        if not tr.is_stream or tr.connected:
            self._transport_warned = ("", 0.0)
            return
        err = getattr(tr, "last_error", "") or "not open yet"
        last_err, last_t = self._transport_warned
        if err != last_err or now - last_t > 30.0:
            self.log.warning("cannot open %s: %s (retrying every %.0f s)", self.conf.mavlink, err, tr.retry_s)
            self._transport_warned = (err, now)
        if not self.link.up:
            self.svc.set_state("degraded", f"cannot open {self.conf.mavlink}: {err}")

    def _stream_loop(self) -> None:
        while not self.svc.stopping:
            if not self._stream_event.wait(0.25):
                if self.truth.origin is None and self.truth.last is not None and self.link.up:
                    try:
                        self._fetch_truth_origin()
                    except Exception as exc:
                        self._loop_error("streams", exc)
                continue
            self._stream_event.clear()
            try:
                self._request_streams()
            except Exception as exc:
                self._loop_error("streams", exc)

    SIH_ORIGIN_PARAMS = ("SIH_LOC_LAT0", "SIH_LOC_LON0", "SIH_LOC_H0")

    def _fetch_truth_origin(self) -> None:
        """Ground truth is flowing (PX4 SIH): read SIH's ground origin once; if PX4 cannot tell,
        the first sample's position is the origin (the vehicle on the ground at boot)."""
        values = []
        for name in self.SIH_ORIGIN_PARAMS:
            plan = commands.plan_request("get_param", param_name=name, timeout_s=2.0,
                                         attempts=self.conf.command_attempts, param_types=self.param_types)
            out = self.run_transaction(plan.spec) if plan.spec is not None else None
            if out is None or not out.ok or out.param_value is None or not math.isfinite(out.param_value):
                break
            values.append(out.param_value)
        if len(values) == 3:
            self.truth.set_origin(*values, source="SIH_LOC_LAT0/LON0/H0")
        else:
            self.truth.fallback_origin()
        self.log.info("ground truth (HIL_STATE_QUATERNION) origin", extra={"fields": {
            "origin": self.truth.origin, "from": self.truth.origin_source}})

    def _request_streams(self) -> None:
        ok, failed = 0, []
        for msg_id, name, hz in self.conf.streams:
            if self.svc.stopping or not self.link.up:
                break
            if hz <= 0:
                continue
            out = self.run_transaction(commands.stream_interval_spec(msg_id, name, hz))
            if out.ok:
                ok += 1
            else:
                failed.append(name)
                self.log.warning("stream rate request failed: %s", out.message)
        self.stats["stream_requests_ok"] += ok
        self.stats["stream_requests_failed"] += len(failed)
        self.log.info("stream rates requested", extra={"fields": {"accepted": ok, "failed": ",".join(failed)}})

    # --- ground station forwarding ------------------------------------------------------

    _GCS_BLOCKED = frozenset({mav.MSG_SET_ATTITUDE_TARGET, mav.MSG_SET_POSITION_TARGET_LOCAL_NED,
                              mav.MSG_SET_POSITION_TARGET_GLOBAL_INT})

    def _gcs_loop(self) -> None:
        parser = mav.MAVLink(None, self.conf.source_system, self.conf.source_component)
        parser.robust_parsing = True
        while not self.svc.stopping:
            try:
                data, _ = self.gcs.recv(0.2)
                if data is not None:
                    self._from_gcs(parser, data)
            except Exception as exc:
                self._loop_error("gcs-forward", exc)
                self.svc.wait(0.01)

    def _from_gcs(self, parser, data: bytes) -> None:
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:
            self.stats["gcs_parse_errors"] += 1
            parser.buf, parser.buf_index = bytearray(), 0
            return
        for m in msgs:
            mid = m._header.msgId if hasattr(m, "_header") else -1
            if mid == mav.mavlink.MAVLINK_MSG_ID_BAD_DATA:
                self.stats["gcs_parse_errors"] += 1
                continue
            if mid in self._GCS_BLOCKED:
                self.stats["gcs_setpoints_dropped"] += 1
                continue
            with self._tx_lock:
                if self.transport.send(bytes(m.get_msgbuf())):
                    self.stats["gcs_forwarded_in"] += 1

    # --- Zenoh -> vehicle: setpoints ----------------------------------------------------

    def _link_ok(self) -> bool:
        return self.link.up and self.target_system is not None

    def _time_boot_ms(self) -> int:
        return (self._px4_now_us() // 1000) & 0xFFFFFFFF

    def _checked_setpoint(self, key: str, payload: bytes, schema: type, check, kind: str):
        """Decode and gate one setpoint (call with ``_sp_lock`` held, so checking and sending are
        one step): the command to send, or None when rejected (counted by reason)."""
        try:
            sp = decode(schema, payload)
        except DecodeError as exc:
            self.gate.reject("malformed")
            self.svc.count_rejection(key, str(exc))
            return None
        v = check(sp, now_us(), link_up=self._link_ok())
        if not v.ok:
            self._rejection_log.warning(v.reason, "%s setpoint rejected: %s (%s)", kind, v.reason, v.detail)
            return None
        return v.command

    def _on_attitude_setpoint(self, key: str, payload: bytes, _rx_us: int) -> None:
        with self._sp_lock:
            command = self._checked_setpoint(key, payload, AttitudeSetpoint, self.gate.check_attitude, "attitude")
            if command is None:
                return
            f = attitude_target_fields(command)
            ts, tc = self._tgt()
            tbm = self._time_boot_ms()
            ok = self._send_packed(lambda enc: mav.pack_set_attitude_target(
                enc, tbm, ts, tc, f["type_mask"], f["q"], f["body_rates"], f["thrust"], f["thrust_body"]))
            if not ok:
                self.stats["setpoint_send_errors"] += 1

    def _on_position_setpoint(self, key: str, payload: bytes, _rx_us: int) -> None:
        with self._sp_lock:
            command = self._checked_setpoint(key, payload, PositionSetpoint, self.gate.check_position, "position")
            if command is None:
                return
            f = position_target_fields(command)
            ts, tc = self._tgt()
            (x, y, z), (vx, vy, vz) = f["position"], f["velocity"]
            msg = mav.mavlink.MAVLink_set_position_target_local_ned_message(
                self._time_boot_ms(), ts, tc, f["frame"], f["type_mask"], x, y, z, vx, vy, vz, 0.0, 0.0, 0.0,
                f["yaw"], 0.0)
            if not self._send_msg(msg):
                self.stats["setpoint_send_errors"] += 1

    # --- Zenoh -> vehicle: commands -----------------------------------------------------

    def run_transaction(self, spec: commands.CommandSpec, t_start: float | None = None) -> commands.Outcome:
        """Run one command to its final answer, at most one per command id at a time.

        The whole thing, waiting for another command with the same id included, fits in
        ``spec.timeout_s`` counted from ``t_start`` (default now): a command that could not start
        in time is answered "busy" and never sent, and one that starts late gets only the time
        left. So nothing reaches the vehicle after its caller's timeout."""
        t0 = mono_s() if t_start is None else t_start
        key = spec.command if spec.kind == "command_long" else ("param", spec.param_name)
        with self._cmd_locks_lock:
            lock = self._cmd_locks.setdefault(key, threading.Lock())
        left = spec.timeout_s - (mono_s() - t0)
        t_wait = mono_s()
        if not lock.acquire(timeout=max(0.0, left)):
            return self._busy(spec, key, mono_s() - t0)
        try:
            waited = mono_s() - t_wait
            left = spec.timeout_s - (mono_s() - t0)
            if left < commands.MIN_TIMEOUT_S:
                return self._busy(spec, key, mono_s() - t0)
            self._cmd_holders[key] = spec.what
            if left < spec.timeout_s:
                spec = dataclasses.replace(spec, timeout_s=left)
            out = self._run_locked(spec)
            if waited >= 0.05:
                out.message += f" (it first waited {waited:.1f} s for another command with the same id)"
            return out
        finally:
            self._cmd_holders.pop(key, None)
            lock.release()

    def _busy(self, spec: commands.CommandSpec, key: object, waited_s: float) -> commands.Outcome:
        other = self._cmd_holders.get(key, "another command")
        return commands.Outcome(ok=False, result_name="BUSY", elapsed_s=round(waited_s, 4),
                                message=f"busy: another command is in progress ({other}); {spec.what} not sent "
                                        f"(waited {waited_s:.1f} s of its {spec.timeout_s:g} s timeout)")

    def _run_locked(self, spec: commands.CommandSpec) -> commands.Outcome:
        tx = commands.Transaction(spec, mono_s())
        with self._tx_cond:
            out = tx.start(mono_s())
            self._active.add(tx)
        try:
            while True:
                if out is not None:
                    self._transmit(out)
                with self._tx_cond:
                    if tx.done:
                        break
                    out = tx.poll(mono_s())
                    if tx.done:
                        break
                    if out is None:
                        self._tx_cond.wait(0.02)
                if self.svc.stopping:
                    return commands.Outcome(ok=False, message=f"{spec.what}: the bridge is stopping",
                                            attempts=tx.attempts)
        finally:
            with self._tx_cond:
                self._active.discard(tx)
                self._tx_cond.notify_all()
        return tx.outcome

    def handle_command(self, req: VehicleCommandRequest,
                       asked_on: str = commands.CONTROLLER_KEY) -> VehicleCommandResult:
        t0 = mono_s()
        self.stats["commands"] += 1
        # who asked: the key is what the mesh authenticates (only the controller and an operator may
        # query the controller key, only an operator the operator key); the requester is its own word
        asker = {"asked_on": asked_on, "requester": req.requester or "?",
                 "mesh": "authenticated" if self.svc.config.identity else "open"}
        refusal = commands.authorise(req.command, force=req.force, in_air=req.in_air, asked_on=asked_on,
                                     armed=self.vehicle.armed, landed_state=self.vehicle.landed_state)
        if refusal:
            self.stats["commands_unauthorised"] += 1
            self.log.warning("command %s refused: %s", req.command, refusal, extra={"fields": asker})
            return VehicleCommandResult(t_us=now_us(), command=str(req.command), ok=False, result_name="UNAUTHORISED",
                                        message=refusal)
        plan = commands.plan_request(
            req.command, mode=req.mode, force=req.force, param_name=req.param_name, param_value=req.param_value,
            timeout_s=req.timeout_s, attempts=self.conf.command_attempts, confirm=self.conf.confirm_heartbeat,
            param_types=self.param_types,
        )
        if plan.spec is None:
            self.log.warning("command refused: %s", plan.error)
            return VehicleCommandResult(t_us=now_us(), command=str(req.command), ok=False, message=plan.error)
        spec = plan.spec
        expired = commands.request_expired(req.pub_us, spec.timeout_s, now_us())
        if expired:
            self.stats["commands_expired"] += 1
            self.log.warning("command refused: %s: %s", spec.what, expired)
            return VehicleCommandResult(t_us=now_us(), command=req.command, ok=False, result_name="EXPIRED",
                                        message=f"{spec.what} not sent: {expired}")
        if not self._link_ok():
            age = self.link.heartbeat_age(mono_s())
            why = ("no PX4 heartbeat received yet" if not self.link.ever_up
                   else f"no PX4 heartbeat for {age:.1f} s")
            return VehicleCommandResult(t_us=now_us(), command=req.command, ok=False,
                                        message=f"link to PX4 is down ({why}); {spec.what} not sent")
        out = self.run_transaction(spec, t_start=t0)
        if out.ok:
            self.stats["commands_ok"] += 1
        elif out.result_name == "BUSY":
            self.stats["commands_busy"] += 1
        if out.param_type is not None:
            self.param_types[spec.param_name] = out.param_type
        self.log.info("command %s: %s", req.command, out.message,
                      extra={"fields": {"ok": out.ok, "result": out.result_name, "attempts": out.attempts,
                                        "elapsed_s": round(mono_s() - t0, 3), **asker}})
        return VehicleCommandResult(
            t_us=now_us(), command=req.command, ok=out.ok, result=out.result, result_name=out.result_name,
            message=out.message, acks=out.acks, status_texts=out.status_texts, attempts=out.attempts,
            elapsed_s=out.elapsed_s, param_value=out.param_value,
        )


# --- entry point ----------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        conf = config_from_args(args)
    except ConfigError as exc:
        print(f"px4_bridge: {exc}", file=sys.stderr)
        return 2
    try:
        with Service(SERVICE, conf.runtime) as svc:
            try:
                bridge = Bridge(conf, svc)
            except OSError as exc:
                svc.log.error("cannot open the MAVLink link %s: %s", conf.mavlink, exc)
                return 1
            bridge.start()
            svc.run_forever()
            failed = svc.exit_reason.startswith("thread ")  # the runtime's mark of a thread that died
    except OSError as exc:
        print(f"px4_bridge: {exc}", file=sys.stderr)
        return 1
    if failed:  # not a clean stop: let a supervisor (systemd, compose) see it and restart us
        print(f"px4_bridge: stopped because {svc.exit_reason}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
