"""A scripted PX4 stand-in speaking MAVLink 2 over real UDP, for the bridge's tests and bench.

It behaves like PX4 SITL's API link where the bridge can tell (PX4's src/modules/mavlink and
src/modules/commander): HEARTBEAT at
1 Hz (type quadrotor, autopilot PX4, custom_mode packing, armed bit), streams at the rates asked
with MAV_CMD_SET_MESSAGE_INTERVAL, two acks for DO_SET_MODE, arming refused in OFFBOARD without
the offboard signal ("Arming denied: Resolve system health failures first"), STATUSTEXT only
after a GCS-typed heartbeat and in PX4's 50-character chunks, parameters with byte-wise integer
encoding, TIMESYNC answers, MAV_CMD_REQUEST_MESSAGE (a HEARTBEAT at once, as PX4 does). Optional:
PX4 SIH's ground truth (HIL_STATE_QUATERNION, ``sih=True``, with its SIH_LOC_* origin parameters),
GPS_RAW_INT, and frames of PX4's dialect that common.xml lacks (``undecoded_hz``: EVENT,
CURRENT_MODE), which spend sequence numbers like any other. Everything the bridge sends is
recorded raw and parsed, so tests assert on the MAVLink bytes that arrived.

Use in-process (``Px4Peer(...).start()``) or as a process:
``python harness/px4_peer.py --bridge-port 14540 --imu-hz 250``.
"""

from __future__ import annotations

import argparse
import math
import os
import socket
import struct
import sys
import threading
import time
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink

from harness.vehicle_model import VehicleModel, Verdict
from services.px4 import mavlink as mav
from services.px4.modes import (
    MAIN_AUTO,
    MAIN_OFFBOARD,
    SUB_AUTO_LAND,
    SUB_AUTO_LOITER,
    pack_custom_mode,
)
from services.px4.sitl import api_port_remote

NAMES = {
    mavlink.MAVLINK_MSG_ID_HIGHRES_IMU: "HIGHRES_IMU",
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: "LOCAL_POSITION_NED",
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: "ATTITUDE_QUATERNION",
    mavlink.MAVLINK_MSG_ID_ATTITUDE: "ATTITUDE",
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: "EXTENDED_SYS_STATE",
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: "SYS_STATUS",
    mavlink.MAVLINK_MSG_ID_ALTITUDE: "ALTITUDE",
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: "GPS_RAW_INT",
    mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION: "HIL_STATE_QUATERNION",
}
DEFAULT_RATES = {"HIGHRES_IMU": 50.0, "LOCAL_POSITION_NED": 28.0, "ATTITUDE_QUATERNION": 41.0, "ATTITUDE": 0.0,
                 "EXTENDED_SYS_STATE": 5.0, "SYS_STATUS": 5.0, "ALTITUDE": 10.0, "GPS_RAW_INT": 0.0,
                 "HIL_STATE_QUATERNION": 0.0}
# PX4 messages that pymavlink's common.xml lacks (PX4's development dialect): id, payload length
UNDECODED = ((410, 12), (436, 9))  # EVENT, CURRENT_MODE
SIH_ORIGIN = (47.397742, 8.545594, 488.0)  # SIH_LOC_LAT0 / LON0 (deg) / H0 (m), PX4's defaults


@dataclass
class Received:
    t: float  # monotonic receive time
    name: str
    msg: object
    raw: bytes
    fields: dict = field(default_factory=dict)  # SET_ATTITUDE_TARGET with thrust_body


class UdpIO:
    """PX4 SITL's API link: bind ``port`` (0 = any), send to ``bridge_port``."""

    def __init__(self, bridge_port: int, port: int = 0) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.bridge = ("127.0.0.1", bridge_port)

    def send(self, buf: bytes) -> None:
        self.sock.sendto(buf, self.bridge)

    def recv(self) -> bytes | None:
        try:
            return self.sock.recvfrom(65535)[0]
        except (TimeoutError, OSError):
            return None

    def close(self) -> None:
        self.sock.close()


class PtyIO:
    """A flight controller on a serial port: the bridge opens ``device`` (a pty slave)."""

    def __init__(self) -> None:
        import tty

        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)  # no echo, no line editing before the bridge opens it
        self.device = os.ttyname(self.slave)
        os.set_blocking(self.master, False)

    def send(self, buf: bytes) -> None:
        try:
            os.write(self.master, buf)
        except BlockingIOError:
            pass

    def recv(self) -> bytes | None:
        import select

        r, _, _ = select.select([self.master], [], [], 0.05)
        if not r:
            return None
        try:
            return os.read(self.master, 65536)
        except (BlockingIOError, OSError):
            return None

    def close(self) -> None:
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass


class TcpServerIO:
    """An autopilot that offers MAVLink on a TCP port (the bridge connects as a client)."""

    def __init__(self, port: int = 0) -> None:
        self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.server.bind(("127.0.0.1", port))
        self.server.listen(1)
        self.server.settimeout(0.05)
        self.port = self.server.getsockname()[1]
        self.conn: socket.socket | None = None
        self.accepted = 0

    def drop(self) -> None:
        """Close the current connection (a cable pulled); the next one is accepted."""
        if self.conn is not None:
            self.conn.close()
            self.conn = None

    def send(self, buf: bytes) -> None:
        if self.conn is not None:
            try:
                self.conn.sendall(buf)
            except OSError:
                self.drop()

    def recv(self) -> bytes | None:
        if self.conn is None:
            try:
                self.conn, _ = self.server.accept()
                self.conn.settimeout(0.05)
                self.accepted += 1
            except (TimeoutError, OSError):
                return None
        try:
            data = self.conn.recv(65536)
        except TimeoutError:
            return None
        except OSError:
            self.drop()
            return None
        if not data:
            self.drop()
        return data or None

    def close(self) -> None:
        self.drop()
        self.server.close()


class Px4Peer:
    """An emulated PX4 API link: binds ``port`` (0 = any), sends to ``bridge_port`` (or speaks over
    another ``io``: PtyIO for serial, TcpServerIO for TCP)."""

    def __init__(self, bridge_port: int = 0, port: int = 0, sysid: int = 1, rates: dict[str, float] | None = None,
                 boot_delay_s: float = 0.0, heartbeat_hz: float = 1.0, verbose: bool = False, io=None,
                 sih: bool = False, undecoded_hz: float = 0.0) -> None:
        self.io = io if io is not None else UdpIO(bridge_port, port)
        self.port = getattr(self.io, "port", 0)
        self.sysid = sysid
        self.mav = mavlink.MAVLink(None, sysid, 1)
        self.parser = mavlink.MAVLink(None, sysid, 1)
        self.parser.robust_parsing = True
        self.rates = dict(DEFAULT_RATES)
        if rates:
            self.rates.update(rates)
        self.heartbeat_hz = heartbeat_hz
        self.verbose = verbose
        self.boot = time.monotonic()
        self.boot_delay_s = boot_delay_s
        self.lock = threading.RLock()
        self.received: list[Received] = []
        self.sent_counts: dict[str, int] = {}
        self.heartbeats_sent: list[tuple[float, str]] = []  # (monotonic time, "periodic" or "requested")
        self.sent_log: dict[str, list[tuple[int, int]]] = {}  # name -> [(sample time, wall ns sent)]
        self.log_sends = False
        # vehicle state: the commander is the shared model's (harness/vehicle_model.py), on the
        # peer's boot clock; the mode itself is PX4's custom_mode here (any main/sub mode)
        self.model = VehicleModel(signal_timeout_s=1.0, boot_delay_s=boot_delay_s)
        self.custom_mode = pack_custom_mode(MAIN_AUTO, SUB_AUTO_LOITER)
        self.landed_state = 1
        self.gcs_seen = False
        self.text_id = 0
        self.params: dict[str, tuple[float, int]] = {
            "MPC_XY_VEL_MAX": (12.0, mav.MAV_PARAM_TYPE_REAL32),
            "COM_OF_LOSS_T": (1.0, mav.MAV_PARAM_TYPE_REAL32),
            "COM_OBL_RC_ACT": (0.0, mav.MAV_PARAM_TYPE_INT32),
            "NAV_RCL_ACT": (2.0, mav.MAV_PARAM_TYPE_INT32),
            "SYS_AUTOSTART": (10040.0, mav.MAV_PARAM_TYPE_INT32),
            "TEST_NEG_INT": (-1.0, mav.MAV_PARAM_TYPE_INT32),
        }
        # PX4 SIH: ground truth on request, SIH's origin as parameters; the truth is this far from it
        self.sih = sih
        self.truth_ned = (12.0, -7.0, -3.5)  # m
        self.truth_q = (-0.8, 0.0, 0.0, 0.6)  # w < 0 (a sign SIH may send); yaw = 2 * atan2(0.6, -0.8)
        if sih:
            for name, v in zip(("SIH_LOC_LAT0", "SIH_LOC_LON0", "SIH_LOC_H0"), SIH_ORIGIN, strict=True):
                self.params[name] = (v, mav.MAV_PARAM_TYPE_REAL32)
        self.gps_fix_type = 3
        self.undecoded_hz = undecoded_hz
        self.undecoded_sent = 0
        # scripting knobs
        self.drop_commands = 0  # ignore this many COMMAND_LONGs (no ack) before answering
        self.silent_commands: set[int] = set()  # never answer these command ids
        self.single_mode_ack = False  # answer DO_SET_MODE with one ack only (not PX4-like)
        self.mode_verdict_delay_s = 0.0  # the commander's DO_SET_MODE verdict this long after the first ack
        self.paused = False  # True: neither send nor answer (PX4 gone)
        self.text_after_ack_s = 0.05  # reason texts trail the ack, as they may on PX4
        self.imu_accel = (-0.03, 0.07, -9.82)
        self.imu_gyro = (0.01, -0.01, 0.005)
        self.baro_alt = 489.8
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._imu_t0 = 1_000_000

    # --- lifecycle ------------------------------------------------------------------

    def start(self) -> Px4Peer:
        for fn in (self._rx_loop, self._stream_loop):
            t = threading.Thread(target=fn, daemon=True)
            t.start()
            self._threads.append(t)
        return self

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(2)
        self.io.close()

    def __enter__(self) -> Px4Peer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # --- helpers --------------------------------------------------------------------

    def boot_us(self) -> int:
        return self._imu_t0 + int((time.monotonic() - self.boot) * 1e6)

    def send_heartbeat(self, why: str = "periodic") -> None:
        # noted before it leaves: the bridge can act on it (and a test read this list) before
        # this thread runs again after the send
        self.heartbeats_sent.append((time.monotonic(), why))
        self._send(self.mav.heartbeat_encode(2, mav.MAV_AUTOPILOT_PX4, self.base_mode(), self.custom_mode,
                                             mav.MAV_STATE_ACTIVE if self.armed else 3))

    def send_undecoded(self, msg_id: int, length: int) -> None:
        """A MAVLink 2 frame pymavlink cannot decode (its CRC_EXTRA unknown): spends a sequence
        number like any other message."""
        if self.paused:
            return
        with self.lock:
            seq = self.mav.seq
            header = struct.pack("<BBBBBBBHB", 0xFD, length, 0, 0, seq, self.sysid, 1, msg_id & 0xFFFF, msg_id >> 16)
            body = header + bytes(range(1, length + 1))
            crc = mavlink.x25crc(body[1:])
            crc.accumulate(bytes([0]))
            buf = body + struct.pack("<H", crc.crc)
            self.mav.seq = (self.mav.seq + 1) & 0xFF
            try:
                self.io.send(buf)
            except OSError:
                return
        self.undecoded_sent += 1

    def _send(self, msg, name: str | None = None) -> None:
        if self.paused:
            return
        # Pack and send under one lock: MAVLink sequence numbers must leave in order, or the
        # bridge rightly counts a gap (PX4 sends each link's stream from one thread).
        with self.lock:
            buf = msg.pack(self.mav)
            self.mav.seq = (self.mav.seq + 1) & 0xFF
            try:
                self.io.send(buf)
            except OSError:
                return
        n = name or msg.get_type()
        self.sent_counts[n] = self.sent_counts.get(n, 0) + 1

    @property
    def armed(self) -> bool:
        return self.model.armed

    @armed.setter
    def armed(self, value: bool) -> None:
        self.model.set_armed(value)

    def _now(self) -> float:
        """The peer's boot clock, s (the model's time)."""
        return time.monotonic() - self.boot

    def offboard_signal(self) -> bool:
        return self.model.offboard_signal(self._now())

    def _verdict(self, command: str, force: bool = False) -> Verdict:
        """The model's commander on the mode this peer is in."""
        self.model.nav = "OFFBOARD" if self.custom_mode == pack_custom_mode(MAIN_OFFBOARD) else "OTHER"
        return self.model.command(command, "OFFBOARD" if command == "set_mode" else None, self._now(), force)

    def prearm_ok(self) -> bool:
        """PX4's MAV_SYS_STATUS_PREARM_CHECK health: arming would pass its checks now."""
        warm = time.monotonic() - self.boot >= self.boot_delay_s
        return warm and (self.custom_mode != pack_custom_mode(MAIN_OFFBOARD) or self.offboard_signal())

    def base_mode(self) -> int:
        return (0x9D if self.armed else 0x1D)

    def statustext(self, severity: int, text: str) -> None:
        """Send a text the way PX4's STATUSTEXT stream does (only to a GCS-typed link)."""
        if not self.gcs_seen:
            return
        tid = self.text_id
        self.text_id = (self.text_id + 1) & 0xFFFF
        data = text.encode()
        seq = 0
        while data:
            chunk, data = data[:50], data[50:]
            self._send(self.mav.statustext_encode(severity, chunk, tid, seq))
            seq += 1
            if len(chunk) < 50:
                break

    def records(self, name: str | None = None) -> list[Received]:
        with self.lock:
            return [r for r in self.received if name is None or r.name == name]

    def clear(self) -> None:
        with self.lock:
            self.received.clear()

    # --- streams --------------------------------------------------------------------

    def _stream_msg(self, name: str, t_us: int):
        m = self.mav
        if name == "HIGHRES_IMU":
            ax, ay, az = self.imu_accel
            gx, gy, gz = self.imu_gyro
            fu = 0x3F | mav.HIGHRES_ABS_PRESSURE | mav.HIGHRES_PRESSURE_ALT | mav.HIGHRES_TEMPERATURE
            return m.highres_imu_encode(t_us, ax, ay, az, gx, gy, gz, 0.2, 0.0, 0.4, 955.8, 0.0, self.baro_alt, 25.0,
                                        fu, 0)
        if name == "LOCAL_POSITION_NED":
            return m.local_position_ned_encode(t_us // 1000, 0.1, -0.2, -0.05, 0.0, 0.0, 0.01)
        if name == "ATTITUDE_QUATERNION":
            return m.attitude_quaternion_encode(t_us // 1000, 1.0, 0.0, 0.0, 0.0, 0.01, -0.01, 0.005)
        if name == "ATTITUDE":
            return m.attitude_encode(t_us // 1000, 0.0, 0.0, 0.0, 0.01, -0.01, 0.005)
        if name == "EXTENDED_SYS_STATE":
            return m.extended_sys_state_encode(0, self.landed_state)
        if name == "SYS_STATUS":
            pre = mav.MAV_SYS_STATUS_PREARM_CHECK
            return m.sys_status_encode(pre, pre, pre if self.prearm_ok() else 0, 100, 12600, 100, 87, 0, 0, 0, 0,
                                       0, 0)
        if name == "ALTITUDE":
            return m.altitude_encode(t_us, self.baro_alt, self.baro_alt, 0.0, 0.0, float("nan"), float("nan"))
        if name == "GPS_RAW_INT":  # PX4 SITL leaves time_usec 0
            lat, lon, h0 = SIH_ORIGIN
            return m.gps_raw_int_encode(0, self.gps_fix_type, round(lat * 1e7), round(lon * 1e7), round(h0 * 1e3),
                                        80, 120, 15, 9000, 14, 0, 500, 800, 200, 0, 0)
        if name == "HIL_STATE_QUATERNION":  # as PX4 SIH: time_usec 0, alt in mm AMSL, velocity in cm/s
            # SIH's origin is its float32 parameters' value (47.397742 is 47.3977432... as a float32)
            lat0, lon0, h0 = (struct.unpack("<f", struct.pack("<f", v))[0] for v in SIH_ORIGIN)
            n, e, d = self.truth_ned
            lat = lat0 + math.degrees(n / 6371000.0)
            lon = lon0 + math.degrees(e / (6371000.0 * math.cos(math.radians(lat0))))
            return m.hil_state_quaternion_encode(0, self.truth_q, 0.01, -0.02, 0.03, round(lat * 1e7), round(lon * 1e7),
                                                 round((h0 - d) * 1e3), 50, -20, -10, 0, 0, 0, 0, -9)
        raise KeyError(name)

    def _stream_loop(self) -> None:
        next_t: dict[str, float] = {}
        next_hb = time.monotonic()
        next_undecoded = time.monotonic()
        k_undecoded = 0
        while not self._stop.is_set():
            now = time.monotonic()
            if self.heartbeat_hz > 0 and now >= next_hb:
                self.send_heartbeat("periodic")
                next_hb += 1.0 / self.heartbeat_hz
                if next_hb < now:
                    next_hb = now + 1.0 / self.heartbeat_hz
            soonest = next_hb
            if self.undecoded_hz > 0:
                if now >= next_undecoded:
                    msg_id, length = UNDECODED[k_undecoded % len(UNDECODED)]
                    k_undecoded += 1
                    self.send_undecoded(msg_id, length)
                    next_undecoded = max(next_undecoded + 1.0 / self.undecoded_hz, now - 0.05)
                soonest = min(soonest, next_undecoded)
            for name, hz in list(self.rates.items()):
                if hz <= 0 or (name == "HIL_STATE_QUATERNION" and not self.sih):  # ground truth: SIH only
                    continue
                nt = next_t.setdefault(name, now)
                if now >= nt:
                    t_us = self.boot_us()
                    msg = self._stream_msg(name, t_us)
                    if self.log_sends and not self.paused:
                        self.sent_log.setdefault(name, []).append((t_us, time.time_ns()))
                    self._send(msg, name)
                    nt += 1.0 / hz
                    if nt < now - 0.05:  # far behind (a stall): do not burst
                        nt = now + 1.0 / hz
                    next_t[name] = nt
                soonest = min(soonest, next_t[name])
            delay = soonest - time.monotonic()
            if delay > 0:
                time.sleep(min(delay, 0.01))

    # --- receiving ------------------------------------------------------------------

    def _rx_loop(self) -> None:
        while not self._stop.is_set():
            data = self.io.recv()
            if data is None:
                continue
            if self.paused:
                continue
            msgs = self.parser.parse_buffer(data) or []
            for m in msgs:
                name = m.get_type()
                fields = {}
                if name == "SET_ATTITUDE_TARGET":
                    fields = mav.unpack_set_attitude_target(m)
                rec = Received(time.monotonic(), name, m, bytes(m.get_msgbuf()), fields)
                with self.lock:
                    self.received.append(rec)
                try:
                    self._handle(m, name)
                except Exception as exc:  # a test peer must not die on odd input
                    print(f"peer: handling {name} failed: {exc}", file=sys.stderr)

    def _ack(self, command: int, result: int, target: tuple[int, int]) -> None:
        self._send(self.mav.command_ack_encode(command, result, 0, 0, target[0], target[1]))

    def _later_texts(self, verdict: Verdict, severity: int) -> None:
        """The verdict's status texts, trailing its ack as they may on PX4."""
        for text in verdict.texts:
            self._later(self.text_after_ack_s, lambda t=text: self.statustext(severity, t))

    def _later(self, delay_s: float, fn) -> None:
        t = threading.Timer(delay_s, fn)
        t.daemon = True
        t.start()

    def _handle(self, m, name: str) -> None:
        src = (m._header.srcSystem, m._header.srcComponent)
        if name == "HEARTBEAT":
            if m.type == mavlink.MAV_TYPE_GCS:
                self.gcs_seen = True
        elif name in ("SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED"):
            self.model.setpoint(getattr(m, "thrust", 0.0), self._now())
        elif name == "COMMAND_LONG":
            self._on_command(m, src)
        elif name == "PARAM_REQUEST_READ":
            pid = m.param_id if isinstance(m.param_id, str) else m.param_id.decode()
            if pid in self.params:
                self._send_param(pid)
        elif name == "PARAM_SET":
            pid = m.param_id if isinstance(m.param_id, str) else m.param_id.decode()
            if pid in self.params:
                _, ptype = self.params[pid]
                raw = mav.payload_of(m).ljust(4, b"\x00")[:4]
                self.params[pid] = (mav.decode_param_value(raw, ptype), ptype)
                self._send_param(pid)
        elif name == "TIMESYNC" and m.tc1 == 0:
            self._send(self.mav.timesync_encode(self.boot_us() * 1000, m.ts1))

    def _send_param(self, pid: str) -> None:
        value, ptype = self.params[pid]
        raw = mav.encode_param_value(value, ptype)
        names = sorted(self.params)
        msg = mavlink.MAVLink_param_value_message(pid.encode(), 0.0, ptype, len(names), names.index(pid))
        payload = struct.pack("<4sHH16sB", raw, len(names), names.index(pid), pid.encode(), ptype)
        with self.lock:
            buf = msg._pack(self.mav, mavlink.MAVLink_param_value_message.crc_extra, payload)
            self.mav.seq = (self.mav.seq + 1) & 0xFF
            if not self.paused:
                self.io.send(buf)

    def _on_command(self, m, src: tuple[int, int]) -> None:
        cmd = m.command
        if cmd in self.silent_commands:
            return
        if self.drop_commands > 0:
            self.drop_commands -= 1
            return
        A, DEN = mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_DENIED
        if cmd == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            name = NAMES.get(int(m.param1))
            if name is not None:
                self.rates[name] = 0.0 if m.param2 < 0 else (1e6 / m.param2 if m.param2 > 0 else DEFAULT_RATES[name])
            self._ack(cmd, A, src)
        elif cmd == mav.MAV_CMD_DO_SET_MODE:
            if not self.single_mode_ack:
                self._ack(cmd, A, src)  # the MAVLink receiver's ack
            main, sub = int(m.param2), int(m.param3)

            def verdict() -> None:  # the commander's
                if main == MAIN_OFFBOARD:
                    v = self._verdict("set_mode")
                    if not v.ok:
                        self._ack(cmd, v.result, src)
                        self._later_texts(v, 4)
                        return
                self.custom_mode = pack_custom_mode(main, sub)
                self._ack(cmd, A, src)

            if self.mode_verdict_delay_s > 0:
                self._later(self.mode_verdict_delay_s, verdict)
            else:
                verdict()
        elif cmd == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            force = abs(m.param2 - mav.ARM_FORCE_MAGIC) < 0.5
            v = self._verdict("arm" if m.param1 >= 0.5 else "disarm", force)
            self._ack(cmd, v.result, src)
            self._later_texts(v, 6 if v.ok else 2)
        elif cmd == mav.MAV_CMD_NAV_LAND:
            v = self._verdict("land")
            if v.ok:
                self.custom_mode = pack_custom_mode(MAIN_AUTO, SUB_AUTO_LAND)
            self._ack(cmd, v.result, src)
        elif cmd == mav.MAV_CMD_REQUEST_MESSAGE:
            # PX4 answers at once: the ack, then the message (HEARTBEAT included, at any rate)
            msg_id = int(m.param1)
            if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
                self._ack(cmd, A, src)
                self.send_heartbeat("requested")
            elif msg_id in NAMES and (NAMES[msg_id] != "HIL_STATE_QUATERNION" or self.sih):
                self._ack(cmd, A, src)
                self._send(self._stream_msg(NAMES[msg_id], self.boot_us()), NAMES[msg_id])
            else:
                self._ack(cmd, DEN, src)
        else:
            self._ack(cmd, mav.MAV_RESULT_UNSUPPORTED, src)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="scripted PX4 MAVLink peer (tests/bench)")
    p.add_argument("--bridge-port", type=int, default=api_port_remote(0))
    p.add_argument("--port", type=int, default=0)
    p.add_argument("--imu-hz", type=float, default=None, help="start HIGHRES_IMU at this rate")
    p.add_argument("--duration-s", type=float, default=math.inf)
    args = p.parse_args(argv)
    rates = {"HIGHRES_IMU": args.imu_hz} if args.imu_hz is not None else None
    peer = Px4Peer(args.bridge_port, args.port, rates=rates).start()
    print(f"peer on 127.0.0.1:{peer.port} -> {args.bridge_port}", flush=True)
    try:
        t_end = time.monotonic() + args.duration_s
        while time.monotonic() < t_end:
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    peer.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
