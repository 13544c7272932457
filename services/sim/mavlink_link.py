"""The emulated PX4's MAVLink API link: MAVLink v2 over UDP, PX4's streams, commands, parameters
and TIMESYNC, wrapped around a ``SimCore``. No clock of its own: ``step_to(steps, mono_s)`` is
driven by the real-time loop in ``app.py`` (or by a test); the socket is given to it.

What it does like PX4 SITL's API link (ROMFS px4-rc.mavlink, src/modules/mavlink):
- HEARTBEAT 1 Hz: type quadrotor, autopilot PX4, base_mode/custom_mode as PX4 packs them.
- Streams at PX4-like default rates, changed by MAV_CMD_SET_MESSAGE_INTERVAL (HIGHRES_IMU up to
  the IMU rate). HIGHRES_IMU carries the raw baro with its ``fields_updated`` bits.
- COMMAND_LONG / COMMAND_INT -> COMMAND_ACK (DO_SET_MODE: two acks, ACCEPTED then the verdict).
- STATUSTEXT only while the link hears HEARTBEATs of type MAV_TYPE_GCS, in 50-char chunks
  with ``id`` / ``chunk_seq`` as PX4's STATUSTEXT stream. Texts raised while no GCS listens wait
  in a queue of the last 8 (uORB mavlink_log's queue length) and go out once a GCS heartbeat
  arrives, unless older than 5 s by then (STATUSTEXT.hpp does not send stale ones).
- PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET, INT32 values byte-wise encoded in the
  float (PX4's MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE), the 4 bytes kept as they are.
- Replies go to the address the last datagram came from (as PX4 updates its UDP partner).
- Anything malformed or unknown is ignored and counted, never raised.

Constants, dialect and the byte-wise parameter encoding come from ``services.px4.mavlink``.
"""

from __future__ import annotations

import math
import socket
from collections import deque
from collections.abc import Callable

from services.px4 import mavlink as mav
from services.px4.mavlink import unpack_set_attitude_target
from services.sim.core import SimCore
from services.sim.params import PX4_PARAM_SPECS
from services.sim.sensors import ned_to_geodetic

GCS_TIMEOUT_S = 3.0
STATUSTEXT_QUEUE_LEN = 8  # uORB mavlink_log ORB_QUEUE_LENGTH
STATUSTEXT_MAX_AGE_US = 5_000_000  # STATUSTEXT.hpp: "don't send stale messages"
STATUSTEXT_MAX_LEN = 126  # mavlink_log.text is char[127]
STATUSTEXT_CHUNK = 50  # STATUSTEXT.text

# message id -> (name, default rate Hz); measured on PX4 SITL's API link
STREAMS: dict[int, tuple[str, float]] = {
    mav.MSG_HEARTBEAT: ("HEARTBEAT", 1.0),
    mav.MSG_SYS_STATUS: ("SYS_STATUS", 5.0),
    mav.MSG_ATTITUDE: ("ATTITUDE", 80.0),
    mav.MSG_ATTITUDE_QUATERNION: ("ATTITUDE_QUATERNION", 40.0),
    mav.MSG_LOCAL_POSITION_NED: ("LOCAL_POSITION_NED", 30.0),
    mav.MSG_HIGHRES_IMU: ("HIGHRES_IMU", 50.0),
    mav.MSG_TIMESYNC: ("TIMESYNC", 10.0),
    mav.MSG_ALTITUDE: ("ALTITUDE", 10.0),
    mav.MSG_EXTENDED_SYS_STATE: ("EXTENDED_SYS_STATE", 5.0),
    # PX4's onboard mode (src/modules/mavlink/mavlink_main.cpp, MAVLINK_MODE_ONBOARD): GPS_RAW_INT
    # on every new fix, the EKF2 global position, home
    mav.MSG_GPS_RAW_INT: ("GPS_RAW_INT", 8.0),
    mav.MSG_GLOBAL_POSITION_INT: ("GLOBAL_POSITION_INT", 50.0),
    mav.MSG_HOME_POSITION: ("HOME_POSITION", 0.5),
    # SIH's ground truth: off on this link, on request (px4-rc.mavlink streams it to SIH's display port)
    mav.MSG_HIL_STATE_QUATERNION: ("HIL_STATE_QUATERNION", 0.0),
}
STREAM_IDS = {v[0]: k for k, v in STREAMS.items()}
MAX_STREAM_HZ = 250.0
# sent after the IMU in this order on every tick
_TICK_STREAMS = (mav.MSG_ATTITUDE, mav.MSG_ATTITUDE_QUATERNION, mav.MSG_LOCAL_POSITION_NED, mav.MSG_ALTITUDE,
                 mav.MSG_GLOBAL_POSITION_INT, mav.MSG_HIL_STATE_QUATERNION, mav.MSG_EXTENDED_SYS_STATE,
                 mav.MSG_SYS_STATUS, mav.MSG_HOME_POSITION, mav.MSG_HEARTBEAT, mav.MSG_TIMESYNC)
GPS_SATELLITES = 10  # SIM_GPS_USED
# sensor_gps_sim's fix quality: eph 0.9 m, epv 1.78 m, s_variance 0.4 m/s, hdop 0.7, vdop 1.1
GPS_H_ACC_MM, GPS_V_ACC_MM, GPS_VEL_ACC_MM_S, GPS_HDOP_CM, GPS_VDOP_CM = 900, 1780, 400, 70, 110

_m = mav.mavlink
# SYS_STATUS sensor bits: gyro, accel, mag, abs pressure, GPS, rate/attitude/z-xy/motor control, AHRS
SENSORS_PRESENT = (_m.MAV_SYS_STATUS_SENSOR_3D_GYRO | _m.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                   | _m.MAV_SYS_STATUS_SENSOR_3D_MAG | _m.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                   | _m.MAV_SYS_STATUS_SENSOR_GPS
                   | _m.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | _m.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                   | _m.MAV_SYS_STATUS_SENSOR_YAW_POSITION | _m.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
                   | _m.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | _m.MAV_SYS_STATUS_AHRS)
# MAV_SYS_STATUS_PREARM_CHECK: present and enabled always; healthy while arming checks pass.
PREARM_CHECK = mav.MAV_SYS_STATUS_PREARM_CHECK
HIGHRES_IMU_BASE_FIELDS = mav.HIGHRES_ACC_GYRO
HIGHRES_IMU_BARO_FIELDS = mav.HIGHRES_ABS_PRESSURE | mav.HIGHRES_PRESSURE_ALT | mav.HIGHRES_TEMPERATURE
# what PX4's Mavlink::send_autopilot_capabilities() claims (0x400: the former SET_ACTUATOR_TARGET)
AUTOPILOT_CAPABILITIES = (
    _m.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | _m.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | _m.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | _m.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | _m.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE | _m.MAV_PROTOCOL_CAPABILITY_FTP
    | _m.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET | _m.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | 0x400 | _m.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION | _m.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | _m.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE | _m.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
)


class MavlinkLink:
    def __init__(self, core: SimCore, sock: socket.socket, target: tuple[str, int], sysid: int = 1,
                 compid: int = 1, counters: dict | None = None, stream_hz: dict[str, float] | None = None,
                 on_truth: Callable[[int], None] | None = None, truth_hz: float = 100.0) -> None:
        self.core = core
        self.sock = sock
        self.target = target
        self.sysid = sysid
        self.compid = compid
        self.counters = counters if counters is not None else {}
        self.mav = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.parser = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.parser.robust_parsing = True
        self.imu_max_hz = core.p.physics_hz / core.imu_div
        self.interval_us: dict[int, int] = {}
        self.default_interval_us: dict[int, int] = {}
        for mid, (name, hz) in STREAMS.items():
            if stream_hz and name in stream_hz:
                hz = stream_hz[name]
            iv = -1 if hz <= 0 else round(1e6 / hz)
            self.default_interval_us[mid] = iv
            self.interval_us[mid] = iv
        self.next_due_us: dict[int, int] = {mid: 0 for mid in STREAMS}
        self.last_gcs_hb_mono: float | None = None
        self.text_id = 0
        self.text_queue: deque[tuple[int, int, str]] = deque(maxlen=STATUSTEXT_QUEUE_LEN)  # (t_us, severity, text)
        self.baro_since_imu = False
        self.last_baro: tuple | None = None
        self.last_gps: tuple | None = None
        self.on_truth = on_truth
        self.truth_div = max(1, round(core.p.physics_hz / truth_hz)) if truth_hz > 0 else 0
        self.mono_s = 0.0
        self.param_names = list(PX4_PARAM_SPECS)

    # --- counters / sending -------------------------------------------------------------

    def count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + n

    def send(self, msg) -> None:
        self.send_frame(msg.pack(self.mav))

    def send_frame(self, buf: bytes) -> None:
        """One packed frame (built with ``self.mav``'s current sequence number)."""
        self.mav.seq = (self.mav.seq + 1) % 256
        try:
            self.sock.sendto(buf, self.target)
            self.count("mavlink_sent")
        except OSError:
            self.count("send_errors")  # e.g. nobody listening yet (ECONNREFUSED on loopback)

    def gcs_connected(self) -> bool:
        return self.last_gcs_hb_mono is not None and self.mono_s - self.last_gcs_hb_mono < GCS_TIMEOUT_S

    # --- receiving ----------------------------------------------------------------------

    def receive(self, data: bytes, addr) -> None:
        """One datagram: parse every MAVLink message in it and handle it."""
        self.count("datagrams_received")
        try:
            msgs = self.parser.parse_buffer(data) or []
        except Exception:
            self.count("parse_errors")
            return
        got_valid = False
        for msg in msgs:
            try:
                t = msg.get_type()
                if t == "BAD_DATA":
                    reason = str(getattr(msg, "reason", ""))
                    self.count("signature_rejected" if "signature" in reason else
                               "unknown_messages" if "unknown" in reason.lower() else "bad_data")
                    continue
                if t.startswith("UNKNOWN"):
                    self.count("unknown_messages")
                    continue
                got_valid = True
                self.handle(msg)
            except Exception:
                self.count("handler_errors")
        # a leftover partial frame in the parser would corrupt the next datagram: UDP frames are
        # self-contained, so start fresh each time
        if self.parser.buf_len() > 0:
            self.count("truncated")
            self.parser.buf = bytearray()
            self.parser.buf_index = 0
            self.parser.expected_length = mav.mavlink.HEADER_LEN_V1 + 2
            self.parser.have_prefix_error = False
        if got_valid and addr is not None and tuple(addr) != tuple(self.target):
            self.target = (addr[0], addr[1])
            self.count("partner_updates")

    def handle(self, msg) -> None:
        t = msg.get_type()
        core = self.core
        ap = core.ap
        now = core.t_us
        self.count("rx_" + t)
        if t == "HEARTBEAT":
            if msg.type == mav.MAV_TYPE_GCS:
                self.last_gcs_hb_mono = self.mono_s
        elif t == "SET_ATTITUDE_TARGET":
            if not self._for_us(msg.target_system, msg.target_component):
                return
            # pymavlink's common.xml lacks the thrust_body extension: read it from the raw payload.
            tb = unpack_set_attitude_target(msg)["thrust_body"] if msg.type_mask & mav.ATT_THRUST_BODY_SET else None
            ok = ap.set_attitude_target(now, msg.type_mask, tuple(msg.q),
                                        (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate), msg.thrust,
                                        tuple(tb) if tb is not None else None)
            if not ok:
                self.count("setpoints_ignored")
        elif t == "SET_POSITION_TARGET_LOCAL_NED":
            if not self._for_us(msg.target_system, msg.target_component):
                return
            ok = ap.set_position_target(now, msg.coordinate_frame, msg.type_mask, (msg.x, msg.y, msg.z),
                                        (msg.vx, msg.vy, msg.vz), msg.yaw, msg.yaw_rate, (msg.afx, msg.afy, msg.afz))
            if not ok:
                self.count("setpoints_ignored")
        elif t in ("COMMAND_LONG", "COMMAND_INT"):
            if not self._for_us(msg.target_system, msg.target_component):
                return
            if t == "COMMAND_LONG":
                params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
            else:
                params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
            self.command(msg.command, params, msg.get_srcSystem(), msg.get_srcComponent())
        elif t == "PARAM_REQUEST_LIST":
            if self._for_us(msg.target_system, msg.target_component):
                for i in range(len(self.param_names)):
                    self._send_param(i)
        elif t == "PARAM_REQUEST_READ":
            if self._for_us(msg.target_system, msg.target_component):
                name = _param_id(msg.param_id)
                if msg.param_index >= 0:
                    idx = msg.param_index if msg.param_index < len(self.param_names) else None
                else:
                    idx = self.param_names.index(name) if name in self.param_names else None
                if idx is None:
                    self.count("param_unknown")
                else:
                    self._send_param(idx)
        elif t == "PARAM_SET":
            if self._for_us(msg.target_system, msg.target_component):
                name = _param_id(msg.param_id)
                if name not in PX4_PARAM_SPECS:
                    self.count("param_unknown")
                    return
                # PX4 reads the 4 bytes as its own type of the parameter (byte-wise for INT32)
                value = mav.decode_param_value(mav.param_value_raw(msg), PX4_PARAM_SPECS[name][1])
                if ap.set_param(name, value):
                    self.count("param_set")
                else:
                    self.count("param_rejected")
                self._send_param(self.param_names.index(name))
        elif t == "TIMESYNC":
            if msg.tc1 == 0:
                self.send(self.mav.timesync_encode(now * 1000, msg.ts1))
            else:
                self.count("timesync_responses")
        else:
            self.count("unhandled_messages")

    def _for_us(self, target_system: int, target_component: int) -> bool:
        if target_system not in (0, self.sysid) or target_component not in (0, self.compid):
            self.count("not_for_us")
            return False
        return True

    def _send_param(self, idx: int) -> None:
        name = self.param_names[idx]
        ptype = PX4_PARAM_SPECS[name][1]
        v = self.core.ap.params[name]
        raw = mav.encode_param_value(round(v) if mav.is_integer_param_type(ptype) else v, ptype)
        self.send_frame(mav.pack_param_value(self.mav, name, raw, ptype, len(self.param_names), idx))

    def command(self, cmd: int, params, src_sys: int, src_comp: int) -> None:
        ap = self.core.ap
        now = self.core.t_us
        results: list[int]
        extra = None
        if cmd == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            results = [self._set_interval(params[0], params[1])]
        elif cmd == mav.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(params[0]) if math.isfinite(params[0]) else -1
            if mid in STREAMS:
                results = [mav.MAV_RESULT_ACCEPTED]
                iv = self.interval_us[mid]
                extra = self.mav.message_interval_encode(mid, iv if iv > 0 else -1)
            else:
                results = [mav.MAV_RESULT_DENIED]
        elif cmd in (mav.MAV_CMD_REQUEST_MESSAGE, mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            mid = mav.MSG_AUTOPILOT_VERSION if cmd == mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES else (
                int(params[0]) if math.isfinite(params[0]) else -1)
            extra = self._one_shot(mid)
            results = [mav.MAV_RESULT_ACCEPTED if extra is not None else mav.MAV_RESULT_DENIED]
        else:
            results = ap.command(now, cmd, *[float(p) for p in params], source_component=src_comp)
        for r in results:
            self.send(self.mav.command_ack_encode(cmd, r, 0, 0, src_sys, src_comp))
        if extra is not None:
            self.send(extra)
        self.flush_texts()

    def _set_interval(self, p1: float, p2: float) -> int:
        if not (math.isfinite(p1) and math.isfinite(p2)):
            return mav.MAV_RESULT_DENIED
        mid = int(p1)
        if mid not in STREAMS:
            return mav.MAV_RESULT_DENIED
        iv = int(p2)
        if iv == 0:
            iv = self.default_interval_us[mid]
        elif iv < 0:
            iv = -1
        else:
            max_hz = self.imu_max_hz if mid == mav.MSG_HIGHRES_IMU else MAX_STREAM_HZ
            iv = max(iv, round(1e6 / max_hz))
        self.interval_us[mid] = iv
        self.next_due_us[mid] = self.core.t_us
        return mav.MAV_RESULT_ACCEPTED

    def _one_shot(self, mid: int):
        if mid == mav.MSG_AUTOPILOT_VERSION:
            return self.mav.autopilot_version_encode(AUTOPILOT_CAPABILITIES, 0x01110000 | 0xFF, 0, 0, 0, [0] * 8,
                                                     [0] * 8, [0] * 8, 0, 0, 0x5151_0000 + self.sysid)
        if mid == mav.MSG_GPS_RAW_INT:
            return self._gps_msg(self.last_gps) if self.last_gps is not None else None
        if mid in STREAMS and mid not in (mav.MSG_HIGHRES_IMU, mav.MSG_TIMESYNC):
            return self._build(mid)
        return None

    # --- streams ------------------------------------------------------------------------

    def after_steps(self) -> None:
        """Call after every advance of the core: sends what has become due."""
        core = self.core
        now = core.t_us
        if core.baro_out:
            self.last_baro = core.baro_out[-1]
            self.baro_since_imu = True
            core.baro_out.clear()
        if core.gps_out:
            g = core.gps_out[-1]
            core.gps_out.clear()
            self.last_gps = g
            if self._due(mav.MSG_GPS_RAW_INT, g[0]):
                self._send_gps(g)
        if core.imu_out:
            s = core.imu_out[-1]
            core.imu_out.clear()
            if self._due(mav.MSG_HIGHRES_IMU, s[0]):
                self._send_imu(s)
        for mid in _TICK_STREAMS:
            if self._due(mid, now):
                if mid == mav.MSG_TIMESYNC:
                    self.send(self.mav.timesync_encode(0, now * 1000))
                else:
                    m = self._build(mid)
                    if m is not None:
                        self.send(m)
        self.flush_texts()
        if self.on_truth is not None and self.truth_div and core.steps % self.truth_div == 0:
            self.on_truth(now)

    def _due(self, mid: int, t_us: int) -> bool:
        iv = self.interval_us[mid]
        if iv <= 0:
            return False
        due = self.next_due_us[mid]
        if t_us + 500 < due:  # half a physics step of slack against rounding
            return False
        nxt = due + iv
        if nxt <= t_us:
            nxt = t_us + iv  # fell behind (or first time): restart the grid, do not burst
        self.next_due_us[mid] = nxt
        return True

    def _send_imu(self, s) -> None:
        fields = HIGHRES_IMU_BASE_FIELDS
        b = self.last_baro
        if b is not None:
            alt, hpa, temp = b[1], b[2], b[3]
        else:
            alt, hpa, temp = 0.0, 0.0, 0.0
        if self.baro_since_imu:
            fields |= HIGHRES_IMU_BARO_FIELDS
            self.baro_since_imu = False
        self.send(self.mav.highres_imu_encode(s[0], s[1], s[2], s[3], s[4], s[5], s[6], 0.0, 0.0, 0.0,
                                              hpa, 0.0, alt, temp, fields, 0))

    def _gps_msg(self, g):
        t_us, lat, lon, alt, vn, ve, _vd = g  # GPS_RAW_INT carries no vertical speed
        speed = math.hypot(vn, ve)
        cog = round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100) % 36000
        return self.mav.gps_raw_int_encode(t_us, 3, round(lat * 1e7), round(lon * 1e7), round(alt * 1000),
                                           GPS_HDOP_CM, GPS_VDOP_CM, round(speed * 100), cog, GPS_SATELLITES,
                                           round(alt * 1000), GPS_H_ACC_MM, GPS_V_ACC_MM, GPS_VEL_ACC_MM_S, 0, 0)

    def _send_gps(self, g) -> None:
        self.send(self._gps_msg(g))

    def _geodetic(self, x: float, y: float, z: float) -> tuple[float, float, float]:
        prm = self.core.ap.params
        return ned_to_geodetic(prm["SIH_LOC_LAT0"], prm["SIH_LOC_LON0"], self.core.p.home_alt_amsl_m, x, y, z)

    def _build(self, mid: int):
        core = self.core
        ap = core.ap
        now = core.t_us
        ms = now // 1000
        enc = self.mav
        if mid == mav.MSG_HEARTBEAT:
            return enc.heartbeat_encode(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, ap.base_mode, ap.custom_mode,
                                        ap.system_status, 3)
        if mid == mav.MSG_ATTITUDE:
            _q, (r, p, y), (wx, wy, wz) = core.sensors.attitude(core.plant, now)
            return enc.attitude_encode(ms, r, p, y, wx, wy, wz)
        if mid == mav.MSG_ATTITUDE_QUATERNION:
            q, _e, (wx, wy, wz) = core.sensors.attitude(core.plant, now)
            return enc.attitude_quaternion_encode(ms, q[0], q[1], q[2], q[3], wx, wy, wz, (0.0, 0.0, 0.0, 0.0))
        if mid == mav.MSG_LOCAL_POSITION_NED:
            x, y, z, vx, vy, vz = core.sensors.local_position(core.plant, now)
            return enc.local_position_ned_encode(ms, x, y, z, vx, vy, vz)
        if mid == mav.MSG_ALTITUDE:
            b = self.last_baro
            amsl = b[1] if b is not None else core.p.home_alt_amsl_m
            x, y, z, vx, vy, vz = core.sensors.local_position(core.plant, now)
            home_amsl = core.p.home_alt_amsl_m
            return enc.altitude_encode(now, amsl, home_amsl - z, -z, -(z - ap.home[2]), math.nan, math.nan)
        if mid == mav.MSG_GLOBAL_POSITION_INT:
            x, y, z, vx, vy, vz = core.sensors.local_position(core.plant, now)
            lat, lon, alt = self._geodetic(x, y, z)
            hdg = round(math.degrees(core.sensors.attitude(core.plant, now)[1][2]) % 360.0 * 100) % 36000
            return enc.global_position_int_encode(ms, round(lat * 1e7), round(lon * 1e7), round(alt * 1000),
                                                  round((ap.home[2] - z) * 1000), round(vx * 100), round(vy * 100),
                                                  round(vz * 100), hdg)
        if mid == mav.MSG_HOME_POSITION:
            hx, hy, hz = ap.home
            lat, lon, alt = self._geodetic(hx, hy, hz)
            return enc.home_position_encode(round(lat * 1e7), round(lon * 1e7), round(alt * 1000), hx, hy, hz,
                                            (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, now)
        if mid == mav.MSG_HIL_STATE_QUATERNION:
            pl = core.plant
            lat, lon, alt = self._geodetic(pl.x, pl.y, pl.z)
            mg = 1000.0 / core.p.gravity_m_s2
            # like PX4: time_usec 0, accelerations in whole m/s^2 (as mG)
            return enc.hil_state_quaternion_encode(0, (pl.qw, pl.qx, pl.qy, pl.qz), pl.wx, pl.wy, pl.wz,
                                                   round(lat * 1e7), round(lon * 1e7), round(alt * 1000),
                                                   round(pl.vx * 100), round(pl.vy * 100), round(pl.vz * 100),
                                                   0, 0, round(int(pl.ax) * mg), round(int(pl.ay) * mg),
                                                   round(int(pl.az) * mg))
        if mid == mav.MSG_EXTENDED_SYS_STATE:
            return enc.extended_sys_state_encode(0, ap.landed_state)
        if mid == mav.MSG_SYS_STATUS:
            health = SENSORS_PRESENT | (PREARM_CHECK if ap.prearm_ok(now) else 0)
            return enc.sys_status_encode(SENSORS_PRESENT | PREARM_CHECK, SENSORS_PRESENT | PREARM_CHECK, health,
                                         250, 16200, -1, 100, 0, 0, 0, 0, 0, 0)
        return None

    def flush_texts(self) -> None:
        """Move the autopilot's new texts into the bounded queue (oldest dropped first) and send
        the queue while a GCS is connected; a text older than 5 s by then is dropped."""
        ap = self.core.ap
        q = self.text_queue
        if ap.texts:
            for item in ap.texts:
                if len(q) == STATUSTEXT_QUEUE_LEN:
                    self.count("statustext_overwritten")
                q.append(item)
            ap.texts.clear()
        if not q or not self.gcs_connected():
            return
        now = self.core.t_us
        while q:
            t_us, sev, text = q.popleft()
            if now - t_us >= STATUSTEXT_MAX_AGE_US:
                self.count("statustext_stale")
                continue
            self.send_statustext(sev, text)

    def send_statustext(self, severity: int, text: str) -> None:
        """PX4's STATUSTEXT stream: 50-byte chunks, same ``id``, increasing ``chunk_seq``."""
        raw = text.encode("utf-8", errors="replace")[:STATUSTEXT_MAX_LEN]
        msg_id = self.text_id
        self.text_id = (self.text_id + 1) % 65536
        seq = 0
        while raw:
            chunk = raw[:STATUSTEXT_CHUNK]
            self.send(self.mav.statustext_encode(severity, chunk, msg_id, seq))
            if len(raw) <= STATUSTEXT_CHUNK:
                break
            raw = raw[STATUSTEXT_CHUNK:]
            seq += 1


def _param_id(pid) -> str:
    if isinstance(pid, bytes):
        pid = pid.decode("ascii", errors="replace")
    return str(pid).split("\x00", 1)[0].strip()
