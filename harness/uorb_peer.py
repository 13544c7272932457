"""A scripted PX4 on the uORB side: a Zenoh client of the bridge's ``--uorb`` router that behaves,
at the keys, like PX4's Zenoh module (src/modules/zenoh): it announces its subscriptions as
rmw_zenoh liveliness tokens, publishes CDR samples on ``0/fmu/out/...`` with the 33-byte
attachment, and collects what arrives on its in-keys. For tests and benches; no vehicle model:
the caller decides what PX4 says (``status``, ``ack``, ``publish``).
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh

from services.px4_bridge.uorb import Registry, build_attachment, in_key, out_key

ZID = "67ffac9f8e25957df29e3f3767c12400"
NODE = "px4_aabbcc00000000000000000000000000"
GID = bytes.fromhex("aabbcc00000000000000000000000000")
QOS = "::,7:,:,:,,"
IN_TOPICS = {"offboard_control_mode": "OffboardControlMode", "vehicle_attitude_setpoint": "VehicleAttitudeSetpoint",
             "trajectory_setpoint": "TrajectorySetpoint", "vehicle_command": "VehicleCommand"}


def token(kind: str, direction: str, topic: str, type_name: str, hash_: str, eid: int) -> str:
    """An rmw_zenoh liveliness token as PX4 declares it (one per publisher MP / subscription MS)."""
    return (f"@ros2_lv/0/{ZID}/0/{eid}/{kind}/%/%/{NODE}/%fmu%{direction}%{topic}/"
            f"px4_msgs::msg::dds_::{type_name}_/RIHS01_{hash_}/{QOS}")


class UorbPeer:
    def __init__(self, locator: str, system_id: int = 2, hashes: dict[str, str] | None = None,
                 on_in: Callable[[str, int, bytes], None] | None = None) -> None:
        """``hashes``: per in-topic, the hash to announce instead of ours (another message version);
        ``on_in(topic, perf_counter_ns, payload)``: called first for every sample on an in-key
        (for timing)."""
        self.registry = Registry.default()
        self.system_id = system_id
        self.on_in = on_in
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._seqs: dict[str, int] = {}  # each publisher numbers its own samples (all under one GID)
        conf = zenoh.Config.from_json5(json.dumps({
            "mode": "client", "connect": {"endpoints": [locator]},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}}))
        self.session = zenoh.open(conf)
        self.received: dict[str, list[tuple[float, dict]]] = {t: [] for t in IN_TOPICS}
        self._lock = threading.Lock()
        self._tokens = []
        self._subs = []
        for eid, (topic, type_name) in enumerate(IN_TOPICS.items(), start=20):
            h = (hashes or {}).get(topic) or self.registry.codec(type_name).hash
            self._tokens.append(self.session.liveliness().declare_token(token("MS", "in", topic, type_name, h, eid)))
            codec = self.registry.codec(type_name)
            self._subs.append(self.session.declare_subscriber(
                in_key(topic, type_name, codec.hash), lambda s, t=topic, c=codec: self._on_in(t, c, s)))

    def _on_in(self, topic: str, codec, sample: zenoh.Sample) -> None:
        ns = time.perf_counter_ns()
        payload = sample.payload.to_bytes()
        if self.on_in is not None:
            self.on_in(topic, ns, payload)
        d = codec.decode(payload)
        with self._lock:
            self.received[topic].append((ns, d))

    def got(self, topic: str) -> list[dict]:
        with self._lock:
            return [d for _, d in self.received[topic]]

    def publish(self, topic: str, type_name: str, fields: dict[str, Any], raw: bytes | None = None,
                hash_: str | None = None) -> None:
        """One sample on ``0/fmu/out/<topic>`` (``raw``: these bytes instead of the encoded fields;
        ``hash_``: announce this type hash in the key instead of ours)."""
        codec = self.registry.codec(type_name)
        payload = raw if raw is not None else codec.encode(fields)
        key = out_key(topic, type_name, hash_ or codec.hash)
        pub = self._pubs.get(key)
        if pub is None:
            pub = self._pubs[key] = self.session.declare_publisher(key)
        seq = self._seqs[key] = self._seqs.get(key, 0) + 1
        pub.put(payload, attachment=build_attachment(seq, int(fields.get("timestamp", 0)), GID))

    def status(self, t_us: int, armed: bool = False, nav_state: int = 4, prearm: bool = True) -> None:
        self.publish("vehicle_status", "VehicleStatus", {
            "timestamp": t_us, "arming_state": 2 if armed else 1, "nav_state": nav_state,
            "nav_state_user_intention": nav_state, "system_id": self.system_id, "component_id": 1,
            "pre_flight_checks_pass": prearm})

    def ack(self, t_us: int, command: int, result: int, target_system: int = 245, target_component: int = 190) -> None:
        self.publish("vehicle_command_ack", "VehicleCommandAck", {
            "timestamp": t_us, "command": command, "result": result, "target_system": target_system,
            "target_component": target_component})

    def imu(self, t_us: int, accel=(0.0, 0.0, -9.81), gyro=(0.0, 0.0, 0.0)) -> None:
        self.publish("sensor_combined", "SensorCombined", {
            "timestamp": t_us, "gyro_rad": gyro, "gyro_integral_dt": 4000, "accelerometer_m_s2": accel,
            "accelerometer_integral_dt": 4000})

    def close(self) -> None:
        for p in self._pubs.values():
            p.undeclare()
        for t in self._tokens:
            t.undeclare()
        self.session.close()

    def __enter__(self) -> UorbPeer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
