"""The bridge's shell on PX4's MAVLink link: sockets, Zenoh, the MAVLink receive thread, a 50 Hz
tick (our heartbeat, TIMESYNC, the link watch, counters and the status), query workers, and logs;
workers.py holds the stream-request and ground-station loops. The parts without I/O: inbound
(MAVLink in -> samples and events), convert, sources, statustext, link (liveness, the autopilot's
pin, gaps, rates, the tick schedule), setpoints (checked setpoints as MAVLink), streams, status,
gcs, tx (one encoder, one lock); instrument (bench only). Shared with the uORB link, at the
bridge's root: the gate and outbound (setpoints), desk, commands and scheduler (vehicle commands),
looptrace, config.
"""

from __future__ import annotations

import threading
import time

from schemas import keys
from schemas.messages import VehicleCommandRequest, VehicleCommandResult
from services.px4 import mavlink as mav
from services.px4_bridge import commands
from services.px4_bridge.config import BridgeConfig
from services.px4_bridge.desk import CommandDesk
from services.px4_bridge.gate import SetpointGate
from services.px4_bridge.looptrace import loop_counters
from services.px4_bridge.mavlink.gcs import GcsFilter
from services.px4_bridge.mavlink.inbound import Inbound, InboundConfig
from services.px4_bridge.mavlink.instrument import INSTRUMENTED, Instrument
from services.px4_bridge.mavlink.link import TickSchedule
from services.px4_bridge.mavlink.setpoints import MavlinkSetpoints
from services.px4_bridge.mavlink.status import health_counters, new_drops, vehicle_status
from services.px4_bridge.mavlink.transport import Transport, open_transport
from services.px4_bridge.mavlink.tx import Tx
from services.px4_bridge.mavlink.workers import GcsForwarder, StreamWorker, TransportWatch
from services.px4_bridge.outbound import SetpointForwarder
from services.px4_bridge.scheduler import CommandScheduler
from services.runtime import (
    RateLimitedLog,
    Service,
    mono_s,
    now_us,
)


class Bridge:
    def __init__(self, conf: BridgeConfig, svc: Service, transport: Transport | None = None) -> None:
        self.conf = conf
        self.svc = svc
        self.log = svc.log
        # the kernel's receive time is a datagram's rx_us (the loop's start, queueing in the socket included)
        self.transport = transport or open_transport(conf.mavlink, kernel_timestamps=True)
        self.gcs: Transport | None = open_transport(conf.gcs_forward) if conf.gcs_forward else None
        self._parser = mav.MAVLink(None, conf.source_system, conf.source_component)
        self._parser.robust_parsing = True
        self._enc = mav.MAVLink(None, conf.source_system, conf.source_component)
        if conf.signing_key is not None:
            # MAVLink 2 signing: everything we send is signed, and only correctly signed messages
            # from the autopilot are taken (an unsigned or forged one counts as signature_rejected)
            mav.setup_signing(self._parser, conf.signing_key)
            mav.setup_signing(self._enc, conf.signing_key)
        self.tx = Tx(self.transport, self._enc, self._tgt, conf.heartbeat_type)
        self._status_lock = threading.Lock()
        self.scheduler = CommandScheduler(self.tx.command, lambda: self.svc.stopping)
        self._errors = RateLimitedLog(self.log, burst=3, every=100)  # unexpected errors, with traceback
        rejection_log = RateLimitedLog(self.log, burst=5, every=200)
        self.setpoints = SetpointForwarder(
            SetpointGate(conf.gate), MavlinkSetpoints(self.tx.packed, self._tgt, self._time_boot_ms), self._link_ok,
            now_us,
            on_malformed=svc.count_rejection,
            on_rejected=lambda kind, source, reason, detail: rejection_log.warning(
                reason, "%s setpoint from %s rejected: %s (%s)", kind, source, reason, detail))
        self.gcs_filter = GcsFilter(conf.source_system, conf.source_component)
        self.instrument = Instrument(conf.instrument_path) if conf.instrument_path else None
        if self.instrument is not None:  # the hook bound here, not checked per message
            self._publish = self._publish_instrumented
        # what the receive path publishes (written out: the key table's test reads them here)
        self.pubs = {
            keys.IMU: svc.publisher(keys.IMU), keys.BARO: svc.publisher(keys.BARO),
            keys.LOCAL_POSITION: svc.publisher(keys.LOCAL_POSITION), keys.ATTITUDE: svc.publisher(keys.ATTITUDE),
            keys.GPS: svc.publisher(keys.GPS), keys.PX4_GROUND_TRUTH: svc.publisher(keys.PX4_GROUND_TRUTH),
            keys.STATUSTEXT: svc.publisher(keys.STATUSTEXT), keys.COMMAND_ACK: svc.publisher(keys.COMMAND_ACK),
        }
        self.pub_status = svc.publisher(keys.VEHICLE_STATUS)
        self.pub_loop = svc.publisher(keys.LOOP_LATENCY)
        imu_hz = next((hz for mid, _n, hz in conf.streams if mid == mav.MSG_HIGHRES_IMU), 0.0) or 250.0
        self.rx = Inbound(
            InboundConfig(target_system=conf.target_system, target_component=conf.target_component,
                          our_system=conf.source_system, link_timeout_s=conf.link_timeout_s, imu_hz=imu_hz,
                          imu_id=conf.imu_id, baro_source=conf.baro_source),
            self._parser, self._publish, self.scheduler.feed, lambda: self.scheduler.busy, self.tx.msg,
            lambda name: self._errors.error(("handler", name), "handling %s failed", name))
        # the receive path's state, shared with the rest of the shell (the same objects)
        rx = self.rx
        self.pin, self.link, self.vehicle, self.clock = rx.pin, rx.link, rx.vehicle, rx.clock
        self.seq, self.rates, self.truth, self.param_types = rx.seq, rx.rates, rx.truth, rx.param_types
        self.stats = {
            "gcs_forwarded_out": 0, "gcs_forwarded_in": 0, "stream_requests_ok": 0, "stream_requests_failed": 0,
            "commands": 0, "commands_ok": 0, "commands_busy": 0, "commands_expired": 0, "commands_unauthorised": 0,
            "loop_errors": 0,
        }  # every key created here: other threads iterate this dict, so no thread may add one later
        self.desk = CommandDesk(self.run_transaction, self._link_down, self.vehicle, self.param_types, self.stats,
                                self.log, conf.command_attempts, conf.confirm_heartbeat,
                                mesh_authenticated=bool(svc.config.identity), mono_s=mono_s, wall_us=now_us,
                                vehicle_id=svc.vehicle)
        self._kernel_ns = 0
        self._recv_perf_ns = 0
        self.stream_worker = StreamWorker(self)
        self.transport_watch = TransportWatch(self.transport, conf.mavlink, self.log, svc.set_state)
        self._threads: list[threading.Thread] = []
        self.schedule = TickSchedule(mono_s(), conf.heartbeat_period_s, conf.timesync_period_s, conf.status_rate_hz)

    # --- lifecycle ----------------------------------------------------------------------

    def start(self) -> None:
        svc = self.svc
        svc.set_state("degraded", f"waiting for a PX4 heartbeat on {self.conf.mavlink}")
        # the loop's path, on Zenoh's receive thread (the gate and one send: short, never blocking)
        svc.subscribe_raw(svc.key(keys.ATTITUDE_SETPOINT), lambda k, p, _rx: self.setpoints.attitude(k, p), direct=True)
        svc.subscribe_raw(svc.key(keys.POSITION_SETPOINT), lambda k, p, _rx: self.setpoints.position(k, p))
        svc.queryable(keys.VEHICLE_COMMAND, lambda r: self.handle_command(r, commands.CONTROLLER_KEY), workers=2)
        svc.queryable(keys.OPERATOR_COMMAND, lambda r: self.handle_command(r, commands.OPERATOR_KEY))
        self._threads = [svc.spawn(self._rx_loop, "mavlink-rx"), svc.spawn(self._tick_loop, "tick"),
                         svc.spawn(self.stream_worker.run, "streams")]
        if self.gcs is not None:
            self._threads.append(svc.spawn(GcsForwarder(self).run, "gcs-forward"))
        svc.on_stop(self._on_stop)
        self.log.info("bridge up", extra={"fields": {
            "mavlink": str(self.conf.mavlink), "heartbeat_type": self.conf.heartbeat_type,
            "sysid": self.conf.source_system, "compid": self.conf.source_component,
            "target_system": self.pin.system or "auto", "gcs_forward": str(self.conf.gcs_forward or "off")}})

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
        busy = self.scheduler.drain(t_end - mono_s())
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

    def _tgt(self) -> tuple[int, int]:
        return self.pin.system or 0, self.conf.target_component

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
                self.loop_error("mavlink-rx", exc)
                self.svc.wait(0.01)  # no busy loop should it repeat

    def loop_error(self, where: str, exc: BaseException) -> None:
        self.stats["loop_errors"] += 1
        self._errors.error(where, "%s loop: %s: %s (continuing)", where, type(exc).__name__, exc)

    def handle_datagram(self, data: bytes, kns: int = 0) -> None:
        """One datagram (or stream chunk) from the autopilot: forward to the GCS, then the receive
        path (inbound.py) publishes what it holds; the shell acts on what happened."""
        self._recv_perf_ns = p0 = time.perf_counter_ns()
        self._kernel_ns = kns
        if self.gcs is not None and self.gcs.send(data):
            self.stats["gcs_forwarded_out"] += 1
        events = self.rx.datagram(data, mono_s(), kns or time.time_ns())
        instr = self.instrument
        if instr is not None and len(instr.receive_ns) < instr.cap:
            instr.receive_ns.append(time.perf_counter_ns() - p0)
        if events:
            self._on_events(events)

    def _poll_texts(self, now: float) -> None:
        events: list = []
        self.rx.poll_texts(now, time.time_ns(), events)
        if events:
            self._on_events(events)

    def _publish(self, topic, msg, mavlink_name: str) -> None:
        self.pubs[topic].put(msg)

    def _publish_instrumented(self, topic, msg, mavlink_name: str) -> None:
        self.pubs[topic].put(msg)
        if mavlink_name in INSTRUMENTED:
            self.instrument.record(mavlink_name, self._kernel_ns, self._recv_perf_ns)

    def _on_events(self, events: list) -> None:
        status = False
        for e in events:
            kind = e.kind
            if kind == "heartbeat":
                self.transport.lock_peer()
            elif kind == "status":
                status = True
            elif kind == "link":
                # announce ourselves at once (on udpin this is the first moment we can): PX4 sends its
                # reason texts only once it has heard a GCS-typed heartbeat on this link
                self.tx.heartbeat()
                self.log.info("link %s", "up" if e.detail == "up" else "back (reconnected)",
                              extra={"fields": {"sysid": self.pin.system, "mode": self.vehicle.nav_state_name,
                                                "armed": self.vehicle.armed, "reconnects": self.link.reconnects}})
                self.svc.counters["link_up"] = 1.0  # the health sent on this change says so already
                self.svc.set_state("running", f"PX4 sysid {self.pin.system} on {self.conf.mavlink}")
                if self.conf.request_streams:
                    self.stream_worker.request()
            elif kind == "text":
                self.log.info("PX4: %s", e.text.text, extra={"fields": {"severity": e.detail}})
            elif kind == "autopilot_found":
                self.log.info("autopilot found", extra={"fields": dict(e.fields)})
            elif kind == "baro_recalibrated":
                self.log.info("PX4 recalibrated its barometer (%s): altimeter reset %d", e.detail,
                              dict(e.fields)["reset_counter"])
        if status:
            self.publish_status()

    def _px4_now_us(self) -> int:
        return self.clock.now_us(time.time_ns() // 1000)

    # --- status -------------------------------------------------------------------------

    def publish_status(self) -> None:
        msg = vehicle_status(self.rx, self.setpoints.snapshot(), mono_s(), self._px4_now_us())
        with self._status_lock:
            self.pub_status.put(msg)

    def _update_counters(self) -> None:
        c = self.svc.counters
        before = dict(c)
        c.update(health_counters(self.stats, self.rx, self.setpoints.snapshot(), self.pubs[keys.IMU].sent,
                                 self.transport, self.setpoints.send_errors))
        c["gcs_parse_errors"] = self.gcs_filter.parse_errors
        c["gcs_setpoints_dropped"] = self.gcs_filter.setpoints_dropped
        loop = self.setpoints.loop_report(1.0)
        self.pub_loop.put(loop)
        c.update(loop_counters(loop))
        c["setpoint_seq_gaps"] = self.setpoints.seq_gaps
        for line in new_drops(before, c, self.transport):
            self.log.warning("%s", line)

    def _tick_loop(self) -> None:
        while not self.svc.wait(0.02):
            try:
                self._tick(mono_s())
            except Exception as exc:  # a bug must not stop the heartbeat and the link watch
                self.loop_error("tick", exc)

    def _tick(self, now: float) -> None:
        if self.link.check(now) == "lost":
            self.transport.unpin()  # a restarted autopilot may come back from another address
            age = self.link.heartbeat_age(now)
            self.log.warning("link lost: no heartbeat from PX4 for %.1f s", age,
                             extra={"fields": {"sysid": self.pin.system}})
            self.svc.counters["link_up"] = 0.0
            self.svc.set_state("degraded", f"link lost: no PX4 heartbeat for {age:.1f} s on {self.conf.mavlink}")
            self.schedule.status_sent(now)
            self.publish_status()
        for job in self.schedule.due(now, self.link.up):
            if job == "heartbeat":
                self.tx.heartbeat()
            elif job == "timesync":
                tc1, ts1 = self.clock.request(time.time_ns())
                self.tx.msg(mav.mavlink.MAVLink_timesync_message(tc1, ts1))
            elif job == "counters":
                self.rates.sample(now)
                self._update_counters()
                self.transport_watch.check(now, self.link.up)
            else:
                self.publish_status()

    # --- Zenoh -> vehicle: setpoints (outbound.py) and commands (desk.py) -------------------

    def _link_ok(self) -> bool:
        return self.link.up and self.pin.system is not None

    def _link_down(self) -> str:
        return "" if self._link_ok() else self.link.down_reason(mono_s()) or "no PX4 system id pinned yet"

    def _time_boot_ms(self) -> int:
        return (self._px4_now_us() // 1000) & 0xFFFFFFFF

    def run_transaction(self, spec: commands.CommandSpec, t_start: float | None = None) -> commands.Outcome:
        return self.scheduler.run(spec, t_start)

    def handle_command(self, req: VehicleCommandRequest,
                       asked_on: str = commands.CONTROLLER_KEY) -> VehicleCommandResult:
        return self.desk.answer(req, asked_on)
