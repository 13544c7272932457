"""px4_bridge over uORB: PX4's Zenoh module to and from the stack's keys (``--uorb LOCATOR``).

The same keys, schemas, setpoint gate and command semantics as the MAVLink bridge (app.py), on
PX4's own topics. PX4's Zenoh module is a zenoh-pico client: this bridge opens a second Zenoh
session, a router of its own listening at LOCATOR, that PX4 connects to; it dials no one, so
PX4's ~1000 samples/s stay off the stack's mesh. PX4's subscriptions (its in-keys, with their
type hashes) are learnt from its liveliness tokens, never hard-coded.

This file is the shell: the two sessions, a tick thread (status, link watch, counters) and logs.
The parts without I/O: uorb/inbound.py (samples -> messages, the vehicle state, PX4's clock),
uorb/outbound.py (setpoints and commands -> samples), and the MAVLink bridge's gate, desk and
scheduler (commands: one transaction per command, PX4's verdict from vehicle_command_ack and
confirmed in vehicle_status).
"""

from __future__ import annotations

import dataclasses
import json
import threading
import time

import zenoh

from schemas import keys
from schemas.messages import LinkStats, VehicleCommandRequest, VehicleCommandResult, VehicleStatus
from services.px4 import modes
from services.px4_bridge import commands
from services.px4_bridge.config import BridgeConfig
from services.px4_bridge.desk import CommandDesk
from services.px4_bridge.gate import AttitudeCommand, PositionCommand, SetpointGate
from services.px4_bridge.looptrace import loop_counters
from services.px4_bridge.outbound import SetpointForwarder
from services.px4_bridge.scheduler import CommandScheduler
from services.px4_bridge.uorb.errors import UorbError
from services.px4_bridge.uorb.inbound import TOPICS, Inbound
from services.px4_bridge.uorb.keys import out_selector, parse_liveliness
from services.px4_bridge.uorb.outbound import UorbOutbound
from services.runtime import RateLimitedLog, Service, isolated_router, mono_s, now_us

_PUBLISHED = {"imu": keys.IMU, "baro": keys.BARO, "attitude": keys.ATTITUDE, "local_position": keys.LOCAL_POSITION,
              "command_ack": keys.COMMAND_ACK, "gps": keys.GPS, "ground_truth": keys.PX4_GROUND_TRUTH}
# what we send, and need PX4 to subscribe, for setpoints and commands
_SETPOINT_TOPICS = ("offboard_control_mode", "vehicle_attitude_setpoint")


class UorbBridge:
    def __init__(self, conf: BridgeConfig, svc: Service) -> None:
        self.conf, self.svc, self.log = conf, svc, svc.log
        self.rx = Inbound(our_system=conf.source_system, our_component=conf.source_component)
        self.tx = UorbOutbound(self.rx.registry, conf.source_system, conf.source_component)
        self.vehicle = self.rx.state
        self.pubs = {name: svc.publisher(topic) for name, topic in _PUBLISHED.items()}
        self.pub_status = svc.publisher(keys.VEHICLE_STATUS)
        self.pub_loop = svc.publisher(keys.LOOP_LATENCY)
        self._status_lock = threading.Lock()
        self._rx_lock = threading.Lock()  # the tick thread and PX4's callbacks both publish it
        self._in_keys: dict[str, str] = {}  # topic -> PX4's in-key (from its liveliness tokens)
        self._in_pubs: dict[str, zenoh.Publisher] = {}
        self._in_lock = threading.Lock()
        self.stats = {"commands": 0, "commands_ok": 0, "commands_busy": 0, "commands_expired": 0,
                      "commands_unauthorised": 0, "in_hash_mismatch": 0, "loop_errors": 0}
        self.scheduler = CommandScheduler(self._transmit, lambda: svc.stopping)
        rejection_log = RateLimitedLog(self.log, burst=5, every=200)
        self.setpoints = SetpointForwarder(
            SetpointGate(conf.gate), self, self._link_ok, now_us, on_malformed=svc.count_rejection,
            on_rejected=lambda kind, source, reason, detail: rejection_log.warning(
                reason, "%s setpoint from %s rejected: %s (%s)", kind, source, reason, detail))
        self.desk = CommandDesk(self._run, self._link_down, self.vehicle, {}, self.stats, self.log,
                                conf.command_attempts, conf.confirm_heartbeat,
                                mesh_authenticated=bool(svc.config.identity), mono_s=mono_s, wall_us=now_us,
                                vehicle_id=svc.vehicle)
        self._errors = RateLimitedLog(self.log, burst=3, every=100)
        self._link_up = False
        self._refused_logged: set[str] = set()
        self._rates_last: tuple[float, dict[str, int]] = (mono_s(), {})
        self.rates_hz: dict[str, float] = {}
        router = isolated_router(conf.uorb_listen, conf.uorb_share)
        try:
            self.px4 = zenoh.open(zenoh.Config.from_json5(json.dumps(router)))
        except zenoh.ZError as exc:
            raise OSError(f"cannot listen for PX4's Zenoh module at {conf.uorb_listen}: {exc}") from None

    # --- lifecycle ----------------------------------------------------------------------

    def start(self) -> None:
        svc = self.svc
        svc.set_state("degraded", f"waiting for PX4's Zenoh module at {self.conf.uorb_listen}")
        # only the topics we read: PX4 publishes ~1000 samples/s more that nothing here uses
        self._subs = [self.px4.declare_subscriber(out_selector(topic), self._on_sample) for topic in TOPICS]
        self._subs.append(self.px4.liveliness().declare_subscriber("@ros2_lv/0/**", self._on_token, history=True))
        # the loop's path, on Zenoh's receive thread (the gate and one send: short, never blocking)
        svc.subscribe_raw(svc.key(keys.ATTITUDE_SETPOINT), lambda k, p, _rx: self.setpoints.attitude(k, p), direct=True)
        svc.subscribe_raw(svc.key(keys.POSITION_SETPOINT), lambda k, p, _rx: self.setpoints.position(k, p))
        svc.queryable(keys.VEHICLE_COMMAND, lambda r: self.handle_command(r, commands.CONTROLLER_KEY), workers=2)
        svc.queryable(keys.OPERATOR_COMMAND, lambda r: self.handle_command(r, commands.OPERATOR_KEY))
        self._tick_thread = svc.spawn(self._tick_loop, "tick")
        svc.on_stop(self._on_stop)
        self.log.info("bridge up (uORB over Zenoh)", extra={"fields": {
            "listen": self.conf.uorb_listen, "sysid": self.conf.source_system, "compid": self.conf.source_component}})

    def _on_stop(self) -> None:
        self._tick_thread.join(3.0)
        busy = self.scheduler.drain(3.0)
        if busy:
            self.log.warning("closing PX4's session with %d commands still running", busy)
        self.px4.close()

    # --- PX4 -> stack -------------------------------------------------------------------

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            att = sample.attachment
            with self._rx_lock:  # one receive path, whichever of Zenoh's threads delivers
                events = self.rx.sample(str(sample.key_expr), sample.payload.to_bytes(),
                                        att.to_bytes() if att is not None else None, time.time_ns() // 1000,
                                        self._publish)
        except Exception as exc:  # a bug must not stop PX4's data: count, log (rate-limited), go on
            self.stats["loop_errors"] += 1
            self._errors.error("sample", "uORB sample %s: %s: %s (continuing)", sample.key_expr,
                               type(exc).__name__, exc)
            return
        for e in events:
            if e.kind == "ack":
                self.scheduler.feed(lambda tx, e=e: tx.on_ack(e.command, e.result, mono_s()))
            elif e.kind in ("status", "heartbeat"):
                v = self.vehicle
                self.scheduler.feed(lambda tx, v=v: tx.on_heartbeat(v.base_mode, v.custom_mode, mono_s()))
                if e.kind == "status":
                    self.publish_status()
            elif e.kind == "reboot":
                self.log.warning("PX4's clock went back: PX4 rebooted")

    def _publish(self, name: str, msg) -> None:
        if name == "ground_truth":
            msg.armed, msg.nav_state_name = self.vehicle.armed, modes.nav_state_name(self.vehicle.nav_state)
        self.pubs[name].put(msg)

    def _on_token(self, sample: zenoh.Sample) -> None:
        try:
            tok = parse_liveliness(str(sample.key_expr))
        except UorbError:
            return  # not one of PX4's topic tokens (its node's, or another rmw_zenoh peer's)
        if tok.kind != "MS" or tok.topic not in self.tx.hashes:
            return
        gone = sample.kind == zenoh.SampleKind.DELETE
        with self._in_lock:
            if gone:
                self._in_keys.pop(tok.topic, None)
                pub = self._in_pubs.pop(tok.topic, None)
                if pub is not None:
                    pub.undeclare()
                return
            if tok.type_name != self.tx.types[tok.topic] or tok.hash != self.tx.hashes[tok.topic]:
                self.stats["in_hash_mismatch"] += 1
                self.log.error("PX4 subscribes %s as %s RIHS01_%s; ours is %s RIHS01_%s: another message version, "
                               "not sent", tok.topic, tok.type_name, tok.hash, self.tx.types[tok.topic],
                               self.tx.hashes[tok.topic])
                return
            key = tok.topic_key().key
            if self._in_keys.get(tok.topic) != key:
                self._in_keys[tok.topic] = key
                self._in_pubs[tok.topic] = self.px4.declare_publisher(key)
                self.log.info("PX4 subscribes %s", key)

    # --- stack -> PX4 -------------------------------------------------------------------

    def _put(self, samples: list[tuple[str, bytes]]) -> bool:
        with self._in_lock:
            pubs = [self._in_pubs.get(topic) for topic, _ in samples]
        if any(p is None for p in pubs):
            return False
        for pub, (_topic, payload) in zip(pubs, samples, strict=True):
            pub.put(payload)
        return True

    def _px4_now_us(self) -> int:
        return self.rx.clock.now_us(time.time_ns() // 1000)

    def attitude(self, cmd: AttitudeCommand) -> bool:  # the SetpointForwarder's sender
        return self._put(self.tx.attitude(cmd, self._px4_now_us()))

    def position(self, cmd: PositionCommand) -> bool:
        return self._put(self.tx.position(cmd, self._px4_now_us()))

    def _transmit(self, send: commands.Send) -> None:
        sample = self.tx.command(send, self.vehicle.system_id, self._px4_now_us())
        if sample is not None and not self._put([sample]):
            self.log.warning("vehicle_command not sent: PX4 does not subscribe it (yet)")

    def _run(self, spec: commands.CommandSpec, t_start: float | None = None) -> commands.Outcome:
        # over uORB only the commander acks (no receiver's ACCEPTED first), and vehicle_status comes
        # on every change: no second ack to wait for, no heartbeat to ask for
        return self.scheduler.run(dataclasses.replace(spec, double_ack=False, heartbeat_request_s=0.0), t_start)

    def handle_command(self, req: VehicleCommandRequest,
                       asked_on: str = commands.CONTROLLER_KEY) -> VehicleCommandResult:
        if req.command in ("get_param", "set_param"):
            self.stats["commands"] += 1
            return VehicleCommandResult(
                t_us=now_us(), command=str(req.command), ok=False, result_name="UNSUPPORTED",
                message=f"{req.command}: PX4's Zenoh module carries no parameter protocol; use the MAVLink bridge")
        return self.desk.answer(req, asked_on)

    def _link_ok(self) -> bool:
        return self._link_up and all(t in self._in_keys for t in _SETPOINT_TOPICS)

    def _link_down(self) -> str:
        if not self._link_up:
            return f"no vehicle_status from PX4 for {self.conf.link_timeout_s:g} s"
        missing = [t for t in ("vehicle_command", *_SETPOINT_TOPICS) if t not in self._in_keys]
        return f"PX4 does not subscribe {', '.join(missing)}" if missing else ""

    # --- tick: link watch, status, counters ---------------------------------------------

    def _tick_loop(self) -> None:
        next_status = next_counters = 0.0
        while not self.svc.wait(0.02):
            try:
                now = mono_s()
                self._watch_link()
                if now >= next_status:
                    next_status = now + 1.0 / self.conf.status_rate_hz
                    self.publish_status()
                if now >= next_counters:
                    next_counters = now + 1.0
                    self._update_counters(now)
            except Exception as exc:
                self.stats["loop_errors"] += 1
                self._errors.error("tick", "tick loop: %s: %s (continuing)", type(exc).__name__, exc)

    def _watch_link(self) -> None:
        age_s = (time.time_ns() // 1000 - self.rx.last_status_rx_us) * 1e-6
        up = self.vehicle.seen and age_s <= self.conf.link_timeout_s
        if up == self._link_up:
            return
        self._link_up = up
        self.svc.counters["link_up"] = 1.0 if up else 0.0
        if up:
            self.log.info("PX4 up over uORB", extra={"fields": {"sysid": self.vehicle.system_id,
                                                                "mode": modes.nav_state_name(self.vehicle.nav_state)}})
            self.svc.set_state("running", f"PX4 sysid {self.vehicle.system_id} over uORB at {self.conf.uorb_listen}")
        else:
            self.log.warning("link lost: no vehicle_status from PX4 for %.1f s", age_s)
            self.svc.set_state("degraded", f"link lost: no vehicle_status for {age_s:.1f} s")
        self.publish_status()

    def publish_status(self) -> None:
        v = self.vehicle
        gate = self.setpoints.snapshot()
        nav = v.nav_state
        main, sub = modes.NAV_STATE_TO_MODE.get(nav, (0, 0))
        msg = VehicleStatus(
            t_us=self._px4_now_us(), rx_us=self.rx.last_status_rx_us, link_up=self._link_ok(), armed=v.armed,
            nav_state=nav, nav_state_name=modes.nav_state_name(nav) if v.seen else "UNKNOWN", main_mode=main,
            sub_mode=sub, base_mode=v.base_mode, custom_mode=v.custom_mode, system_status=v.system_status,
            landed_state=v.landed_state, landed_state_name=v.landed_state.name, failsafe=v.failsafe,
            prearm_ok=v.prearm_ok, sysid=v.system_id,
            link=LinkStats(rates_hz=dict(self.rates_hz), received=self.rx.stats["samples"],
                           seq_gaps=self.rx.stats["seq_gaps"], parse_errors=self.rx.stats["malformed"],
                           timesync_offset_us=self.rx.clock.offset_us or 0),
            setpoints_forwarded=gate.forwarded, setpoint_rejections=gate.rejections,
            setpoint_sources=gate.sources, setpoint_holder=gate.holder)
        with self._status_lock:
            self.pub_status.put(msg)

    def _update_counters(self, now: float) -> None:
        t0, counts0 = self._rates_last
        counts = dict(self.rx.rates)
        if now > t0:
            self.rates_hz = {k: round((n - counts0.get(k, 0)) / (now - t0), 1) for k, n in counts.items()}
        self._rates_last = (now, counts)
        gate = self.setpoints.snapshot()
        c = self.svc.counters
        c.update(self.stats)
        c.update({f"uorb_{k}": v for k, v in self.rx.stats.items()})
        c.update(self.rx.imu_timing.counters())  # the same names as over MAVLink
        c.update(self.rx.baro.counters())
        c.update(link_up=1.0 if self._link_up else 0.0, imu_published=self.pubs["imu"].sent,
                 setpoints_forwarded=gate.forwarded, setpoints_rejected=sum(gate.rejections.values()),
                 setpoint_send_errors=self.setpoints.send_errors, px4_reboots=self.rx.clock.reboots)
        loop = self.setpoints.loop_report(1.0)
        self.pub_loop.put(loop)
        c.update(loop_counters(loop))
        c["setpoint_seq_gaps"] = self.setpoints.seq_gaps
        for key, why in list(self.rx.refused.items()):
            if key not in self._refused_logged:
                self._refused_logged.add(key)
                self.log.warning("uORB key refused: %s (%s); its samples are counted, not decoded", key, why)
