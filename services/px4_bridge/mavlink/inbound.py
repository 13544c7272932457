"""Vehicle -> stack: what the bridge publishes from the autopilot's MAVLink bytes.

Pure: no sockets, no Zenoh, no clock of its own. The shell gives each datagram with its receive
times and three ports:

- ``publish(topic, message, mavlink_name)``: a sample for a key (ImuSample on sensors/imu, ...);
- ``feed(fn)``: hand something that arrived to the running command transactions (acks,
  heartbeats, status texts, parameter values; see scheduler.py);
- ``send(mavlink_message)``: a reply the autopilot asked for (its TIMESYNC requests);

and reads what happened besides from the returned :class:`Event` list (link up, the autopilot
found, a status text joined, the barometer recalibrated, the vehicle's state changed).

What it keeps: the autopilot it talks to (link.AutopilotPin), the link's liveness, sequence gaps
and rates (link.py), PX4's clock (services/px4/clock.py), PX4's state (convert.VehicleState), the streams'
converters and which of two streams of one quantity is published (sources.py).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from schemas import keys
from schemas.messages import CommandAck, SeqGaps, StatusText
from services.px4 import mavlink as mav
from services.px4.clock import Px4Clock
from services.px4_bridge import commands
from services.px4_bridge.mavlink import convert
from services.px4_bridge.mavlink.link import Admit, AutopilotPin, LinkMonitor, RateMeter
from services.px4_bridge.mavlink.sources import ATTITUDE_FALLBACK_AFTER_S, BARO_FALLBACK_AFTER_S, PreferredSource
from services.px4_bridge.mavlink.statustext import JoinedText, StatusTextJoiner
from services.px4_bridge.samples import BaroConverter

Publish = Callable[[keys.Topic, Any, str], None]
Feed = Callable[[Callable[[commands.Transaction], "commands.Send | None"]], None]
Send = Callable[[Any], None]

# counters of the receive path (the shell copies them into the health message)
STATS = ("rx_datagrams", "rx_messages", "parse_errors", "signature_rejected", "unknown_messages", "other_systems",
         "other_components", "undecoded_messages", "handler_errors", "truth_published", "gps_published",
         "baro_recalibrations", "non_finite_dropped")


@dataclass(frozen=True)
class Event:
    """Something the shell acts on or logs. ``kind``: "heartbeat" (from our autopilot: the
    transport pins its address), "link" (``detail`` "up" or "reconnected"), "autopilot_found",
    "text" (``text`` the joined StatusText, ``detail`` its severity), "baro_recalibrated", "status"
    (PX4's state changed: publish the vehicle status)."""

    kind: str
    detail: str = ""
    text: JoinedText | None = None
    fields: tuple[tuple[str, Any], ...] = ()


@dataclass(frozen=True)
class InboundConfig:
    target_system: int | None  # learnt from the first autopilot heartbeat when None
    target_component: int
    our_system: int  # acks addressed to another system are not ours
    link_timeout_s: float
    imu_hz: float
    imu_id: int
    baro_source: str  # "auto", "highres_imu" or "altitude"


class Inbound:
    def __init__(self, conf: InboundConfig, parser, publish: Publish, feed: Feed, busy: Callable[[], bool],
                 send: Send, on_handler_error: Callable[[str], None] = lambda name: None) -> None:
        """``busy``: are command transactions running (else nothing is fed); ``on_handler_error``
        is called inside the ``except`` of a handler that raised (the shell logs the traceback)."""
        self.conf = conf
        self._parser = parser  # a pymavlink MAVLink object (robust parsing, signing set up by the shell)
        self._publish = publish
        self._feed = feed
        self.busy = busy
        self._send = send
        self._on_handler_error = on_handler_error
        self.stats = dict.fromkeys(STATS, 0)  # every key created here: the health thread iterates it
        self.pin = AutopilotPin(conf.target_system, conf.target_component)
        self.link = LinkMonitor(conf.link_timeout_s)
        self.seq = SeqGaps(modulo=256)  # MAVLink's uint8 sequence, per (sysid, compid)
        self.rates = RateMeter()
        self.clock = Px4Clock(timesync=True)  # the newest IMU sample and TIMESYNC
        self.vehicle = convert.VehicleState()
        self.joiner = StatusTextJoiner()
        self.imu = convert.ImuConverter(nominal_dt_s=1.0 / (conf.imu_hz or 250.0), imu_id=conf.imu_id)
        self.baro = BaroConverter()
        self.truth = convert.TruthConverter()
        baro_mode = {"auto": "auto", "highres_imu": "preferred", "altitude": "fallback"}[conf.baro_source]
        self.baro_source = PreferredSource(BARO_FALLBACK_AFTER_S, baro_mode)  # HIGHRES_IMU, else ALTITUDE
        self.attitude_source = PreferredSource(ATTITUDE_FALLBACK_AFTER_S)  # ATTITUDE_QUATERNION, else ATTITUDE
        self.param_types: dict[str, int] = {}
        self.last_heartbeat_rx_us = 0
        self._odom_reset_counter = 0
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

    # --- entry points -----------------------------------------------------------------

    def datagram(self, data: bytes, now_s: float, wall_ns: int) -> list[Event]:
        """One datagram (or stream chunk) from the autopilot; ``now_s`` monotonic, ``wall_ns``
        the host wall clock at its arrival."""
        stats = self.stats
        stats["rx_datagrams"] += 1
        events: list[Event] = []
        try:
            msgs = self._parser.parse_buffer(data)
        except Exception:  # robust_parsing makes this rare; never let a byte stop the receive path
            stats["parse_errors"] += 1
            self._parser.buf = bytearray()
            self._parser.buf_index = 0
            return events
        if msgs:
            rx_us = wall_ns // 1000
            for m in msgs:
                try:
                    self._dispatch(m, rx_us, now_s, wall_ns, events)
                except Exception:
                    stats["handler_errors"] += 1
                    self._on_handler_error(m.get_type())
        if self.joiner.pending:
            self.poll_texts(now_s, wall_ns, events)
        return events

    def poll_texts(self, now_s: float, wall_ns: int, events: list[Event]) -> None:
        """Status texts whose last chunk never came are published after the joiner's hold."""
        if self.joiner.pending:
            for j in self.joiner.poll(now_s):
                self._emit_text(j, wall_ns // 1000, now_s, wall_ns, events)

    def px4_now_us(self, now_s: float, wall_ns: int) -> int:
        return self.clock.now_us(wall_ns // 1000)

    # --- dispatch -----------------------------------------------------------------------

    def _dispatch(self, m, rx_us: int, now: float, wall_ns: int, events: list[Event]) -> None:
        hdr = m._header
        mid = hdr.msgId
        stats = self.stats
        if mid < 0:
            if mid == mav.mavlink.MAVLINK_MSG_ID_BAD_DATA:
                if "signature" in str(getattr(m, "reason", "")):
                    stats["signature_rejected"] += 1
                else:
                    stats["parse_errors"] += 1
                return
            stats["unknown_messages"] += 1
            # a message of PX4's dialect that common.xml lacks: it still spent a sequence number,
            # and skipping it would count a false gap for every one (about 2.5/s from PX4 SITL)
            raw = mav.raw_header(m.get_msgbuf())
            if raw is not None and raw[1] == self.pin.system:
                stats["undecoded_messages"] += 1
                self.seq.update(raw[0], (raw[1], raw[2]))
            return
        sysid = hdr.srcSystem
        verdict = self.pin.admit(sysid, hdr.srcComponent, (m.autopilot, m.type) if mid == mav.MSG_HEARTBEAT else None)
        if verdict is Admit.OTHER_SYSTEM:
            stats["other_systems"] += 1
            return
        if verdict is Admit.FOUND:
            events.append(Event("autopilot_found", fields=(("sysid", sysid), ("autopilot", m.autopilot),
                                                           ("type", m.type))))
        self.seq.update(hdr.seq, (sysid, hdr.srcComponent))
        self.link.on_message(now)
        stats["rx_messages"] += 1
        self.rates.count(m._type)
        h = self._handlers.get(mid)
        if h is None:
            return
        if hdr.srcComponent != self.conf.target_component and mid != mav.MSG_STATUSTEXT:
            stats["other_components"] += 1
            return
        h(m, rx_us, now, wall_ns, events)

    # --- handlers -----------------------------------------------------------------------

    def _on_heartbeat(self, m, rx_us: int, now: float, wall_ns: int, events: list[Event]) -> None:
        event = self.link.on_heartbeat(now)
        events.append(Event("heartbeat"))
        self.last_heartbeat_rx_us = rx_us
        changed = self.vehicle.on_heartbeat(m.base_mode, m.custom_mode, m.system_status, m.type, m.autopilot)
        if self.busy():
            self._feed(lambda tx: tx.on_heartbeat(m.base_mode, m.custom_mode, now))
        if event is not None:
            if event == "reconnected":
                self.seq.reset()
                self.clock.reset_timesync()
            events.append(Event("link", event))
            changed = True
        if changed:
            events.append(Event("status"))

    def _on_highres_imu(self, m, rx_us: int, now: float, wall_ns: int, events: list[Event]) -> None:
        s = self.imu.convert(m, rx_us)
        if s is None:
            return
        self.clock.observe(s.t_us, rx_us)
        self._publish(keys.IMU, s, "HIGHRES_IMU")
        if m.fields_updated & mav.HIGHRES_PRESSURE_ALT and self.baro_source.preferred_wanted:
            b = self.baro.convert(s.t_us, m.pressure_alt, rx_us)
            if b is not None and self.baro_source.take_preferred(now):
                self._publish(keys.BARO, b, "HIGHRES_IMU")

    def _on_altitude(self, m, rx_us: int, now: float, wall_ns: int, events: list[Event]) -> None:
        # ALTITUDE.altitude_monotonic is a copy of PX4's last vehicle_air_data however old, stamped
        # with the send time (src/modules/mavlink/streams/ALTITUDE.hpp): once PX4's barometer
        # stops it repeats the last height for ever, which BaroConverter drops as stale
        if self.baro_source.take_fallback(now):
            b = self.baro.convert(m.time_usec, m.altitude_monotonic, rx_us)
            if b is not None:
                self._publish(keys.BARO, b, "ALTITUDE")

    def _on_local_position(self, m, rx_us: int, now: float, wall_ns: int, events: list[Event]) -> None:
        self._publish(keys.LOCAL_POSITION, convert.local_position(m, rx_us, self._odom_reset_counter),
                      "LOCAL_POSITION_NED")

    def _on_gps_raw_int(self, m, rx_us: int, now: float, wall_ns: int, events: list[Event]) -> None:
        g = convert.gps_sample(m, self.clock.sample_us(rx_us), rx_us)
        if g is not None:
            self._publish(keys.GPS, g, "GPS_RAW_INT")
            self.stats["gps_published"] += 1

    def _on_hil_state_quaternion(self, m, rx_us: int, now: float, wall_ns: int, events: list[Event]) -> None:
        # PX4 leaves time_usec 0: stamp it with the IMU's clock (sent in the same loop as HIGHRES_IMU)
        g = self.truth.convert(m, self.clock.sample_us(rx_us), rx_us)
        if g is not None:
            self._publish(keys.PX4_GROUND_TRUTH, g, "HIL_STATE_QUATERNION")
            self.stats["truth_published"] += 1

    def _on_odometry(self, m, rx_us: int, now: float, wall_ns: int, events: list[Event]) -> None:
        self._odom_reset_counter = getattr(m, "reset_counter", 0)

    def _on_attitude_quaternion(self, m, rx_us: int, now: float, wall_ns: int, events: list[Event]) -> None:
        a = convert.attitude_from_quaternion(m, rx_us)
        if a is None:
            self.stats["non_finite_dropped"] += 1
        elif self.attitude_source.take_preferred(now):
            self._publish(keys.ATTITUDE, a, "ATTITUDE_QUATERNION")

    def _on_attitude(self, m, rx_us: int, now: float, wall_ns: int, events: list[Event]) -> None:
        if self.attitude_source.take_fallback(now):
            a = convert.attitude_from_euler(m, rx_us)
            if a is None:
                self.stats["non_finite_dropped"] += 1
            else:
                self._publish(keys.ATTITUDE, a, "ATTITUDE")

    def _on_extended_sys_state(self, m, rx_us: int, now: float, wall_ns: int, events: list[Event]) -> None:
        if self.vehicle.on_extended_sys_state(m.landed_state):
            events.append(Event("status"))

    def _on_sys_status(self, m, rx_us: int, now: float, wall_ns: int, events: list[Event]) -> None:
        if self.vehicle.on_sys_status(m.battery_remaining, m.onboard_control_sensors_present,
                                      m.onboard_control_sensors_health):
            events.append(Event("status"))

    def _on_statustext(self, m, rx_us: int, now: float, wall_ns: int, events: list[Event]) -> None:
        src = (m._header.srcSystem, m._header.srcComponent)
        for j in self.joiner.add(src, m.severity, m.text, getattr(m, "id", 0), getattr(m, "chunk_seq", 0), now):
            self._emit_text(j, rx_us, now, wall_ns, events)

    def _emit_text(self, j: JoinedText, rx_us: int, now: float, wall_ns: int, events: list[Event]) -> None:
        sev = mav.SEVERITY_NAMES.get(j.severity, str(j.severity))
        self._publish(keys.STATUSTEXT, StatusText(t_us=self.clock.now_us(wall_ns // 1000), rx_us=rx_us,
                                                  severity=j.severity, severity_name=sev, text=j.text), "STATUSTEXT")
        events.append(Event("text", sev, text=j))
        if self.busy():
            self._feed(lambda tx: tx.on_statustext(j.text, now))

    def _on_command_ack(self, m, rx_us: int, now: float, wall_ns: int, events: list[Event]) -> None:
        self._publish(keys.COMMAND_ACK, CommandAck(
            t_us=self.clock.now_us(wall_ns // 1000), rx_us=rx_us, command=m.command, result=m.result,
            result_name=commands.result_name(m.result), progress=m.progress, result_param2=m.result_param2),
            "COMMAND_ACK")
        if getattr(m, "target_system", 0) in (0, self.conf.our_system) and self.busy():
            self._feed(lambda tx: tx.on_ack(m.command, m.result, now))

    def _on_param_value(self, m, rx_us: int, now: float, wall_ns: int, events: list[Event]) -> None:
        name = m.param_id if isinstance(m.param_id, str) else m.param_id.decode("ascii", "replace")
        name = name.split("\x00", 1)[0]
        self.param_types[name] = m.param_type
        if name.startswith("CAL_BARO") and name.endswith("_OFF"):
            # PX4 broadcasts a parameter it changes: its barometer offset calibration (its
            # auto-calibration against GPS moves pressure_alt ~0.5 m a few seconds after boot)
            self.baro.recalibrated()
            self.stats["baro_recalibrations"] += 1
            events.append(Event("baro_recalibrated", name, fields=(("reset_counter", self.baro.reset_counter),)))
        if self.busy():
            raw = mav.param_value_raw(m)
            self._feed(lambda tx: tx.on_param_value(name, raw, m.param_type, now))

    def _on_timesync(self, m, rx_us: int, now: float, wall_ns: int, events: list[Event]) -> None:
        reply = self.clock.on_timesync(m.tc1, m.ts1, wall_ns)
        if reply is not None:
            self._send(mav.mavlink.MAVLink_timesync_message(*reply))
