"""The bridge over uORB (``--uorb``) as a real process, its router reached by a scripted PX4 Zenoh
client (harness/uorb_peer.py) with real CDR samples, liveliness tokens and attachments; the
stack's side seen through a real Zenoh session: samples typed on their keys, the setpoint gate
asserted on what PX4's in-keys received, a command answered from vehicle_command_ack and
confirmed in vehicle_status, and bad input (malformed CDR, another message version, a type on
the wrong topic) counted, never forwarded."""

from __future__ import annotations

import json
import threading
import time

import pytest
import zenoh

from harness.processes import Collector, ServiceProcess, client, free_port_base, stack_env, wait_until
from harness.uorb_peer import UorbPeer
from schemas import keys
from schemas.messages import (
    AttitudeSetpoint,
    ImuSample,
    PositionSetpoint,
    ServiceStatus,
    VehicleCommandRequest,
    VehicleStatus,
)
from services.px4 import mavlink as mav
from services.runtime import now_us
from services.runtime.config import UORB_PORT_OFFSET


class Rig:
    def __init__(self, peer_hashes: dict[str, str] | None = None, *bridge_args: str) -> None:
        self.base = free_port_base()
        self.locator = f"tcp/127.0.0.1:{self.base + UORB_PORT_OFFSET}"
        self.bridge = ServiceProcess.module("services.px4_bridge", "--uorb", self.locator, *bridge_args,
                                            env=stack_env(self.base))
        self.peer: UorbPeer | None = None
        try:
            self.peer = wait_until(lambda: _try_peer(self.locator, peer_hashes), 20.0, "the bridge's uORB router")
            self.c = client(self.base)
            self.c.__enter__()
        except BaseException:
            self.close()
            raise
        self.status, self.imu, self.health = Collector(), Collector(), Collector()
        self.c.subscribe(keys.VEHICLE_STATUS, self.status)
        self.c.subscribe(keys.IMU, self.imu)
        self.c.subscribe(keys.SERVICE_STATUS, self.health, key=keys.health_key("1", "px4_bridge"))
        self.px4_on_mesh: list[str] = []  # PX4's own keys seen on the stack's mesh: none, unless shared
        self.c.subscribe_raw("0/fmu/**", lambda k, _p, _rx: self.px4_on_mesh.append(k))
        self.att_pub = self.c.publisher(keys.ATTITUDE_SETPOINT)
        self.pos_pub = self.c.publisher(keys.POSITION_SETPOINT)
        self.px4_us = 10_000_000
        self.armed = False
        self.nav_state = 4
        self._stop = threading.Event()
        self._beat = threading.Thread(target=self._heartbeat, daemon=True)
        self._beat.start()

    def _heartbeat(self) -> None:  # PX4's vehicle_status at 2 Hz (and now and then the IMU)
        while not self._stop.wait(0.1):
            self.px4_us += 100_000
            self.peer.status(self.px4_us, armed=self.armed, nav_state=self.nav_state)

    def close(self) -> None:
        if hasattr(self, "_stop"):
            self._stop.set()
            self._beat.join(2)
        if hasattr(self, "c"):
            self.c.close()
        if self.peer is not None:
            self.peer.close()
        self.bridge.stop()

    def __enter__(self) -> Rig:
        return self

    def __exit__(self, exc_type, *exc) -> None:
        out = self.bridge.output()
        self.close()
        if exc_type is not None:
            print("---- bridge output ----\n" + out[-6000:])

    def wait_link(self) -> VehicleStatus:
        return wait_until(lambda: (s := self.status.snapshot()) and s[-1].link_up and s[-1], 20.0, "link_up")

    def counters(self) -> dict[str, float]:
        h: list[ServiceStatus] = self.health.snapshot()
        return h[-1].counters if h else {}


def _try_peer(locator: str, hashes) -> UorbPeer | None:
    try:
        peer = UorbPeer(locator, hashes=hashes)
    except Exception:
        return None
    return peer


def test_px4_samples_arrive_typed_and_setpoints_reach_px4_in_keys_through_the_gate():
    with Rig() as rig:
        st = rig.wait_link()
        assert st.sysid == 2 and st.nav_state_name == "AUTO_LOITER" and st.prearm_ok is True and not st.armed
        for i in range(5):
            rig.peer.imu(rig.px4_us + i * 4000, accel=(0.1, -0.2, -9.8), gyro=(0.01, 0.02, 0.03))
        imu: ImuSample = wait_until(lambda: len(rig.imu) >= 5 and rig.imu.snapshot()[-1], 5.0, "ImuSample")
        assert imu.accel_m_s2 == pytest.approx((0.1, -0.2, -9.8), abs=1e-6)
        assert imu.gyro_rad_s == pytest.approx((0.01, 0.02, 0.03), abs=1e-6) and imu.gyro_dt_s == pytest.approx(0.004)
        assert imu.rx_us > 0

        rig.att_pub.put(AttitudeSetpoint(t_us=now_us(), q_wxyz=(1.0, 0.0, 0.0, 0.0), thrust=0.42, source="test"))
        att = wait_until(lambda: rig.peer.got("vehicle_attitude_setpoint"), 5.0, "vehicle_attitude_setpoint")
        (ocm,) = rig.peer.got("offboard_control_mode")
        assert ocm["attitude"] and not ocm["position"] and not ocm["velocity"]
        assert att[0]["q_d"] == [1.0, 0.0, 0.0, 0.0] and att[0]["thrust_body"] == pytest.approx([0, 0, -0.42])
        # the gate holds here as on MAVLink: a stale one, a NaN one, a non-unit quaternion never reach PX4
        rig.att_pub.put(AttitudeSetpoint(t_us=now_us() - 2_000_000, q_wxyz=(1.0, 0, 0, 0), thrust=0.4, source="test"))
        rig.att_pub.put(AttitudeSetpoint(t_us=now_us(), q_wxyz=(1.0, 0, 0, 0), thrust=float("nan"), source="test"))
        rig.att_pub.put(AttitudeSetpoint(t_us=now_us(), q_wxyz=(0.5, 0, 0, 0), thrust=0.4, source="test"))
        s = wait_until(lambda: (x := rig.status.snapshot()[-1]) and sum(x.setpoint_rejections.values()) >= 3 and x,
                       5.0, "three rejections")
        assert set(s.setpoint_rejections) >= {"stale", "non_finite"} and s.setpoints_forwarded == 1
        assert len(rig.peer.got("vehicle_attitude_setpoint")) == 1

        rig.pos_pub.put(PositionSetpoint(t_us=now_us(), x_ned_m=1.0, y_ned_m=2.0, z_ned_m=-3.0, yaw_rad=0.5,
                                         source="test"))
        traj = wait_until(lambda: rig.peer.got("trajectory_setpoint"), 5.0, "trajectory_setpoint")[0]
        assert traj["position"] == [1.0, 2.0, -3.0] and traj["yaw"] == pytest.approx(0.5)
        assert all(v != v for v in traj["velocity"])  # NaN: not controlled
        assert rig.peer.got("offboard_control_mode")[-1]["position"]
        assert rig.px4_on_mesh == []  # ~all of PX4's traffic stayed on the bridge's router


def test_px4s_topics_reach_another_router_only_when_shared():
    base = free_port_base()
    far = f"tcp/127.0.0.1:{base + 9}"
    zconf = {"mode": "router", "listen": {"endpoints": [far]},
             "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}}
    seen: list[str] = []
    with zenoh.open(zenoh.Config.from_json5(json.dumps(zconf))) as other:
        sub = other.declare_subscriber("0/fmu/out/**", lambda s: seen.append(str(s.key_expr)))
        with Rig(None, "--uorb-share", far) as rig:
            rig.wait_link()
            wait_until(lambda: any("vehicle_status" in k for k in seen), 15.0, "PX4's vehicle_status at the far router")
            assert rig.px4_on_mesh == []
        sub.undeclare()


def test_a_command_is_answered_from_px4s_ack_and_confirmed_in_its_status():
    with Rig() as rig:
        rig.wait_link()

        def px4_answers() -> None:  # PX4's commander: ack the arm, then report armed
            cmd = wait_until(lambda: rig.peer.got("vehicle_command"), 5.0, "vehicle_command")[0]
            assert cmd["command"] == mav.MAV_CMD_COMPONENT_ARM_DISARM and cmd["param1"] == 1.0
            assert cmd["target_system"] == 2 and cmd["target_component"] == 1 and cmd["from_external"]
            assert cmd["source_system"] == 245 and cmd["source_component"] == 190
            rig.peer.ack(rig.px4_us, cmd["command"], 0)
            rig.armed = True

        t = threading.Thread(target=px4_answers)
        t.start()
        req = VehicleCommandRequest(command="arm", timeout_s=3.0)
        res = rig.c.query(keys.VEHICLE_COMMAND, req, timeout_s=8.0)
        t.join(5)
        assert res.ok and res.result_name == "ACCEPTED", res.message
        # parameters have no uORB protocol: refused at once, with why
        t0 = time.monotonic()
        res = rig.c.query(keys.VEHICLE_COMMAND, VehicleCommandRequest(command="get_param", param_name="MPC_XY_P"),
                          timeout_s=8.0)
        assert not res.ok and res.result_name == "UNSUPPORTED" and "MAVLink" in res.message
        assert time.monotonic() - t0 < 2.0


def test_bad_px4_input_is_counted_and_never_published():
    bad_hash = "0" * 64
    with Rig(peer_hashes={"vehicle_attitude_setpoint": bad_hash}) as rig:
        wait_until(lambda: (s := rig.status.snapshot()) and s[-1].sysid == 2, 20.0, "PX4's status")
        n0 = len(rig.imu)
        rig.peer.publish("sensor_combined", "SensorCombined", {"timestamp": 1}, raw=b"\x00\x01\x00\x00\x01\x02")
        rig.peer.publish("sensor_combined", "SensorCombined", {"timestamp": 1}, raw=b"garbage!")
        rig.peer.publish("sensor_combined", "SensorCombined", {"timestamp": 1}, hash_=bad_hash)  # another version
        rig.peer.publish("sensor_combined", "VehicleStatus", {"timestamp": 1})  # a type on the wrong topic
        c = wait_until(lambda: (c := rig.counters()) and c.get("uorb_malformed", 0) >= 2
                       and c.get("uorb_hash_mismatch", 0) >= 1 and c.get("uorb_unknown_type", 0) >= 1 and c,
                       8.0, "the rejections counted")
        assert c["in_hash_mismatch"] >= 1  # PX4 subscribes vehicle_attitude_setpoint in another version
        time.sleep(0.3)
        assert len(rig.imu) == n0
        # our setpoints cannot reach a subscription of another version: refused as link not ready
        rig.att_pub.put(AttitudeSetpoint(t_us=now_us(), q_wxyz=(1.0, 0, 0, 0), thrust=0.4, source="test"))
        time.sleep(0.5)
        assert rig.peer.got("vehicle_attitude_setpoint") == [] and rig.peer.got("offboard_control_mode") == []
        assert not rig.status.snapshot()[-1].link_up
