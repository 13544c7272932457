"""The bridge as a real process against a scripted PX4 peer over real UDP (harness/px4_peer.py),
seen through a real Zenoh session: streams, commands (confirmed by heartbeats the bridge asks PX4
for), the setpoint gate asserted on the MAVLink bytes the peer received, setpoint publisher death,
link loss and reconnect, GCS forwarding, PX4 SIH's ground truth, messages pymavlink cannot decode."""

from __future__ import annotations

import math
import signal
import socket
import time

import pytest

from harness.processes import Collector, ServiceProcess, client, free_port_base, free_udp_port, stack_env, wait_until
from harness.px4_peer import SIH_ORIGIN, Px4Peer
from schemas import keys
from schemas.codec import decode, encode
from schemas.messages import (
    AttitudeSetpoint,
    BaroAltitude,
    CommandAck,
    GpsSample,
    GroundTruth,
    ImuSample,
    LocalPosition,
    PositionSetpoint,
    Px4Attitude,
    ServiceStatus,
    StatusText,
    VehicleCommandRequest,
    VehicleCommandResult,
    VehicleStatus,
)
from services.px4 import mavlink as mav
from services.runtime import now_us


class Rig:
    """bridge process + scripted peer + Zenoh test client on hermetic ports."""

    def __init__(self, *bridge_args: str, peer: bool = True, **peer_kw) -> None:
        self.base = free_port_base()
        self.bridge_port = free_udp_port()
        self.env = stack_env(self.base)
        self.bridge = ServiceProcess.module(
            "services.px4_bridge", "--mavlink", f"udpin:127.0.0.1:{self.bridge_port}", *bridge_args, env=self.env)
        try:
            self.peer = Px4Peer(self.bridge_port, **peer_kw).start() if peer else None
            self.c = client(self.base)
            self.c.__enter__()
        except BaseException:
            self.bridge.stop()
            raise
        self.got: dict[str, Collector] = {}
        for t in (keys.IMU, keys.BARO, keys.LOCAL_POSITION, keys.ATTITUDE, keys.VEHICLE_STATUS, keys.STATUSTEXT,
                  keys.COMMAND_ACK, keys.GPS, keys.PX4_GROUND_TRUTH):
            self.got[t.name] = Collector()
            self.c.subscribe(t, self.got[t.name])
        self.health = Collector()
        self.c.subscribe(keys.SERVICE_STATUS, self.health, key=keys.health_key("1", "px4_bridge"))
        self.att_pub = self.c.publisher(keys.ATTITUDE_SETPOINT)
        self.pos_pub = self.c.publisher(keys.POSITION_SETPOINT)

    def close(self) -> None:
        try:
            self.c.close()
        finally:
            try:
                if self.peer is not None:
                    self.peer.stop()
            finally:
                self.bridge.stop()

    def __enter__(self) -> Rig:
        return self

    def __exit__(self, exc_type, *exc) -> None:
        out = self.bridge.output()
        self.close()
        if exc_type is not None:
            print("---- bridge output ----\n" + out[-6000:])

    def status(self) -> VehicleStatus | None:
        items = self.got["vehicle_status"].snapshot()
        return items[-1] if items else None

    def wait_link(self, up: bool = True, timeout_s: float = 20.0) -> VehicleStatus:
        return wait_until(lambda: (s := self.status()) is not None and s.link_up == up and s, timeout_s,
                          f"VehicleStatus.link_up == {up}")

    def cmd(self, command: str, key=keys.VEHICLE_COMMAND, **kw):
        req = VehicleCommandRequest(command=command, **kw)
        return self.c.query(key, req, timeout_s=req.timeout_s + 5.0)

    def sat(self) -> list:
        return self.peer.records("SET_ATTITUDE_TARGET")

    def put_att(self, **kw) -> None:
        base = {"t_us": now_us(), "q_wxyz": (1.0, 0.0, 0.0, 0.0), "thrust": 0.2}
        base.update(kw)
        self.att_pub.put(AttitudeSetpoint(**base))


def _nearest_imu(imu: list[ImuSample], rx_us: int) -> ImuSample:
    return min(imu, key=lambda s: abs(s.rx_us - rx_us))


def test_every_stream_arrives_typed_on_its_key():
    with Rig() as rig:
        rig.wait_link(True)
        p = rig.peer
        # the bridge asked for the stream rates it needs and announces itself as a GCS at 1 Hz
        wanted = (mav.MSG_HIGHRES_IMU, mav.MSG_LOCAL_POSITION_NED, mav.MSG_ATTITUDE_QUATERNION,
                  mav.MSG_EXTENDED_SYS_STATE, mav.MSG_SYS_STATUS, mav.MSG_GPS_RAW_INT, mav.MSG_HIL_STATE_QUATERNION)

        def all_requested() -> dict[int, float] | None:
            got = {int(r.msg.param1): r.msg.param2 for r in p.records("COMMAND_LONG") if r.msg.command == 511}
            return got if all(m in got for m in wanted) else None

        # one command per stream, in turn: wait for the whole set, not the first
        intervals = wait_until(all_requested, 10, "every stream's interval requested")
        assert intervals[mav.MSG_HIGHRES_IMU] == 4000.0
        assert intervals[mav.MSG_LOCAL_POSITION_NED] == 20000.0
        assert intervals[mav.MSG_ATTITUDE_QUATERNION] == 20000.0
        assert intervals[mav.MSG_EXTENDED_SYS_STATE] == 200000.0 and intervals[mav.MSG_SYS_STATUS] == 200000.0
        assert intervals[mav.MSG_GPS_RAW_INT] == 100000.0 and intervals[mav.MSG_HIL_STATE_QUATERNION] == 20000.0
        # never HEARTBEAT's: PX4 refuses to change it (MavlinkReceiver::set_message_interval)
        assert mav.MSG_HEARTBEAT not in intervals
        hbs = p.records("HEARTBEAT")
        assert hbs and all(r.msg.type == 6 and r.msg.autopilot == 8 for r in hbs)
        assert all(r.msg._header.srcSystem == 245 and r.msg._header.srcComponent == 190 for r in hbs)

        p.statustext(2, "Preflight Fail: this text is longer than fifty characters, so it comes in chunks")
        time.sleep(1.5)
        g = rig.got
        imu = wait_until(lambda: len(g["imu"]) > 100 and g["imu"].snapshot(), 10, "IMU samples")
        s = imu[-1]
        assert isinstance(s, ImuSample)
        assert s.accel_m_s2 == pytest.approx((-0.03, 0.07, -9.82), abs=1e-5)
        assert s.gyro_rad_s == pytest.approx((0.01, -0.01, 0.005), abs=1e-6)
        assert s.pressure_alt_m == pytest.approx(489.8, abs=1e-3)
        assert 0 < s.t_us < 10**10 and abs(s.rx_us - now_us()) < 5_000_000 and s.pub_us >= s.rx_us
        dts = [x.accel_dt_s for x in imu[-50:]]
        assert 0.002 < sorted(dts)[len(dts) // 2] < 0.006  # ~250 Hz after the request
        seqs = [x.seq for x in imu]
        assert seqs == sorted(seqs)

        baro = wait_until(lambda: g["baro"].snapshot(), 5, "baro")
        assert isinstance(baro[-1], BaroAltitude) and baro[-1].pressure_alt_amsl_m == pytest.approx(489.8, abs=1e-3)
        assert baro[-1].z_ned_m == pytest.approx(0.0, abs=1e-3)
        lp = wait_until(lambda: g["local_position"].snapshot(), 5, "local position")[-1]
        assert isinstance(lp, LocalPosition) and lp.z_ned_m == pytest.approx(-0.05, abs=1e-6) and lp.t_us % 1000 == 0
        att = wait_until(lambda: g["attitude"].snapshot(), 5, "attitude")[-1]
        assert isinstance(att, Px4Attitude) and att.q_wxyz == (1.0, 0.0, 0.0, 0.0)
        gps = wait_until(lambda: g["gps"].snapshot(), 5, "GPS")[-1]
        assert isinstance(gps, GpsSample) and gps.fix_type == 3 and gps.lat_deg == pytest.approx(SIH_ORIGIN[0])
        assert g["px4_ground_truth"].snapshot() == []  # no SIH: PX4 sends no HIL_STATE_QUATERNION
        assert att.rollspeed_rad_s == pytest.approx(0.01, abs=1e-6)

        st = rig.status()
        assert isinstance(st, VehicleStatus)
        assert st.link_up and st.sysid == 1 and not st.armed
        assert st.nav_state == 4 and st.nav_state_name == "AUTO_LOITER" and (st.main_mode, st.sub_mode) == (4, 3)
        assert st.landed_state_name == "ON_GROUND" and st.battery_remaining_pct == 87 and not st.failsafe
        assert st.prearm_ok is True  # SYS_STATUS' PREARM_CHECK health bit
        assert st.link.seq_gaps == 0
        wait_until(lambda: rig.status().link.rates_hz.get("HIGHRES_IMU", 0) > 150, 10, "~250 Hz IMU rate in status")
        assert st.link.timesync_rtt_us > 0 and st.link.timesync_offset_us != 0
        assert st.rx_us > 0
        # 5 Hz (+ on change); over 3 s, wide bounds: a loaded machine delays ticks, changes add some
        rate = len([x for x in g["vehicle_status"].snapshot() if x.pub_us > now_us() - 3_000_000]) / 3.0
        assert 2.0 <= rate <= 20.0, rate

        text = wait_until(lambda: g["statustext"].snapshot(), 5, "status text")[-1]
        assert isinstance(text, StatusText) and text.severity_name == "CRITICAL"
        assert text.text == "Preflight Fail: this text is longer than fifty characters, so it comes in chunks"

        assert rig.cmd("set_mode", mode="HOLD").ok
        # already in HOLD: the heartbeat may confirm before the second ack even arrived
        acks = wait_until(lambda: (a := [a for a in g["command_ack"].snapshot() if a.command == 176]) and
                          len(a) >= 2 and a, 5, "both acks")
        time.sleep(0.2)
        acks = [a for a in g["command_ack"].snapshot() if a.command == 176]
        assert all(isinstance(a, CommandAck) and a.result_name == "ACCEPTED" and a.rx_us > 0 for a in acks)
        assert len(acks) == 2  # PX4's double ack, both published raw
        health = wait_until(lambda: rig.health.snapshot(), 5, "bridge health")[-1]
        assert isinstance(health, ServiceStatus) and health.state == "running" and health.counters["link_up"] == 1.0


def test_arm_mode_land_round_trips_through_the_queryable():
    with Rig() as rig:
        rig.wait_link(True)
        p = rig.peer
        r = rig.cmd("set_mode", mode="offboard")
        assert r.ok and r.result_name == "ACCEPTED" and r.acks == [0, 0], r.message
        assert "heartbeat confirms OFFBOARD" in r.message
        # in OFFBOARD without the offboard signal PX4 would not arm: the status says so up front
        wait_until(lambda: rig.status().prearm_ok is False, 5, "prearm_ok False in OFFBOARD without signal")
        # rule 2: arming in OFFBOARD without the offboard signal is refused, with PX4's reason
        r = rig.cmd("arm")
        assert not r.ok and r.result == 1 and r.result_name == "TEMPORARILY_REJECTED"
        assert r.message == ("PX4 refused arming (TEMPORARILY_REJECTED): "
                             "Arming denied: Resolve system health failures first")
        assert r.status_texts == ["Arming denied: Resolve system health failures first"]
        assert not p.armed
        # stream setpoints, then arm: accepted and confirmed by the heartbeat
        stop = time.monotonic() + 30
        armed = None
        t_next = time.monotonic()
        while time.monotonic() < stop and armed is None:
            rig.put_att(thrust=0.1)
            if len(rig.sat()) >= 10:
                armed = rig.cmd("arm", timeout_s=4.0)
            t_next += 0.05
            time.sleep(max(0.0, t_next - time.monotonic()))
        assert armed is not None and armed.ok, armed.message if armed else "no setpoints reached the peer"
        assert rig.status().prearm_ok is True
        assert "heartbeat confirms armed" in armed.message
        # confirmed by the heartbeat the bridge asked for, within milliseconds: PX4's "Armed by
        # external command" may trail the answer; it is published as a status text all the same
        wait_until(lambda: any(t.text == "Armed by external command" for t in rig.got["statustext"].snapshot()), 5,
                   "PX4's arming text")
        assert p.armed
        wait_until(lambda: rig.status().armed, 5, "armed in the VehicleStatus")
        r = rig.cmd("land")
        assert r.ok and "AUTO_LAND" in r.message, r.message
        wait_until(lambda: rig.status().nav_state_name == "AUTO_LAND", 5, "AUTO_LAND in the status")
        r = rig.cmd("disarm")
        assert r.ok and not p.armed, r.message
        # bad requests: clear errors, never exceptions
        r = rig.cmd("set_mode", mode="WARP")
        assert not r.ok and "unknown mode 'WARP'" in r.message and "OFFBOARD" in r.message
        r = rig.cmd("takeoff_now")
        assert not r.ok and "unknown command" in r.message and r.attempts == 0
        # parameters (PX4's byte-wise int32 encoding)
        r = rig.cmd("get_param", param_name="TEST_NEG_INT")
        assert r.ok and r.param_value == -1.0
        # a safety parameter (the offboard-loss action) is the operator's alone, on the operator key
        r = rig.cmd("set_param", param_name="COM_OBL_RC_ACT", param_value=4)
        assert not r.ok and r.result_name == "UNAUTHORISED" and "only an operator" in r.message, r.message
        assert p.params["COM_OBL_RC_ACT"][0] != 4.0
        r = rig.cmd("set_param", key=keys.OPERATOR_COMMAND, param_name="COM_OBL_RC_ACT", param_value=4)
        assert r.ok and r.param_value == 4.0 and p.params["COM_OBL_RC_ACT"] == (4.0, 6)
        r = rig.cmd("set_param", param_name="MPC_XY_VEL_MAX", param_value=7.5)
        assert r.ok and p.params["MPC_XY_VEL_MAX"][0] == 7.5
        r = rig.cmd("get_param", param_name="NO_SUCH_PARAM", timeout_s=1.0)
        assert not r.ok and r.result_name == "TIMEOUT" and "NO_SUCH_PARAM" in r.message


def test_resend_when_no_ack_and_a_clear_timeout():
    with Rig() as rig:
        rig.wait_link(True)
        p = rig.peer
        time.sleep(1.0)  # let the stream requests finish
        p.drop_commands = 1
        r = rig.cmd("set_mode", mode="HOLD", timeout_s=3.0)
        assert r.ok and r.attempts == 2, r.message
        confirmations = [x.msg.confirmation for x in p.records("COMMAND_LONG") if x.msg.command == 176]
        assert confirmations == [0, 1]
        p.silent_commands = {400}
        t0 = time.monotonic()
        r = rig.cmd("arm", timeout_s=1.5)
        took = time.monotonic() - t0
        assert not r.ok and r.result == -1 and r.result_name == "TIMEOUT" and r.attempts == 3
        assert "no COMMAND_ACK for MAV_CMD_COMPONENT_ARM_DISARM after 3 attempt(s)" in r.message
        assert 1.4 <= took <= 6.0
        assert len([x for x in p.records("COMMAND_LONG") if x.msg.command == 400]) == 3


def test_px4s_late_verdict_decides_and_expired_requests_are_never_sent():
    with Rig() as rig:
        rig.wait_link(True)
        p = rig.peer
        assert rig.cmd("arm").ok and p.armed  # rule 3: armed in Hold
        # (confirmed within milliseconds: let PX4's trailing "Armed by external command" arrive first,
        # or it counts among the texts of the next command)
        wait_until(lambda: any(t.text == "Armed by external command" for t in rig.got["statustext"].snapshot()), 5,
                   "PX4's arming text")
        # rule 4, with the commander's verdict 1.5 s after the receiver's ACCEPTED (beyond the 1 s window)
        p.mode_verdict_delay_s = 1.5
        r = rig.cmd("set_mode", mode="OFFBOARD", timeout_s=4.0)
        assert not r.ok and r.result == 1 and r.result_name == "TEMPORARILY_REJECTED" and r.acks == [0, 1], r
        assert r.message == ("PX4 refused mode change to OFFBOARD (TEMPORARILY_REJECTED): "
                             "Switching to Offboard is currently not available")
        p.mode_verdict_delay_s = 0.0
        # a request its caller sent 10 s ago (stuck in a queue): refused, never sent
        p.clear()
        req = VehicleCommandRequest(command="disarm", timeout_s=3.0, pub_us=now_us() - 10_000_000)
        replies = list(rig.c.session.get(rig.c.key(keys.VEHICLE_COMMAND), payload=encode(req), timeout=10))
        res = decode(VehicleCommandResult, replies[0].ok.payload.to_bytes())
        assert not res.ok and res.result_name == "EXPIRED" and "expired before it could be sent" in res.message
        time.sleep(0.5)
        assert not [x for x in p.records("COMMAND_LONG") if x.msg.command == 400] and p.armed


def test_onboard_heartbeat_type_gets_no_reason_texts():
    with Rig("--heartbeat-type", "onboard") as rig:
        rig.wait_link(True)
        p = rig.peer
        assert all(r.msg.type == 18 and r.msg._header.srcComponent == 191 for r in p.records("HEARTBEAT"))
        assert rig.cmd("set_mode", mode="OFFBOARD").ok
        r = rig.cmd("arm")
        assert not r.ok and r.result_name == "TEMPORARILY_REJECTED" and r.status_texts == []
        assert r.message == "PX4 refused arming (TEMPORARILY_REJECTED)"


def test_bad_setpoints_never_reach_the_mavlink_side_and_are_counted():
    with Rig() as rig:
        rig.wait_link(True)
        # wait until our publisher is matched: a probe setpoint shows up at the peer
        wait_until(lambda: (rig.put_att(thrust=0.11), len(rig.sat()) > 0)[1], 15, "a probe setpoint at the peer")
        time.sleep(0.3)
        rig.peer.clear()
        base_rej = dict(rig.status().setpoint_rejections)
        nan = float("nan")
        sends = [
            {"thrust": 0.31},  # good
            {"q_wxyz": (nan, 0.0, 0.0, 0.0)},
            {"q_wxyz": (1.0, float("inf"), 0.0, 0.0)},
            {"thrust": nan},
            {"thrust": 1.5},
            {"thrust": -0.2},
            {"q_wxyz": (1.1, 0.0, 0.0, 0.0)},
            {"thrust": None},
            {"thrust": 0.3, "thrust_body": (0.0, 0.0, -0.3)},
            {"thrust": None, "thrust_body": (0.0, 0.0, -1.7)},
            {"thrust": None, "thrust_body": (0.9, 0.9, 0.9)},  # every component in [-1, 1], |tb| 1.56
            {"thrust": None, "thrust_body": (0.0, 0.0, 0.4)},  # pushes the vehicle down
            {"t_us": now_us() - 1_000_000},  # stale
            {"t_us": now_us() + 1_000_000},  # from the future
            {"t_us": 0},
        ]
        for kw in sends:
            rig.put_att(**kw)
            time.sleep(0.02)
        rig.c.session.put(rig.c.key(keys.ATTITUDE_SETPOINT), b"\x93\x01\x02 not a setpoint")
        rig.c.session.put(rig.c.key(keys.ATTITUDE_SETPOINT), b"")
        dup = AttitudeSetpoint(t_us=now_us(), q_wxyz=(1.0, 0.0, 0.0, 0.0), thrust=0.32)
        rig.att_pub.put(dup)
        time.sleep(0.05)
        rig.att_pub.put(dup)  # the same setpoint again: sent once only
        time.sleep(0.05)
        rig.put_att(thrust=None, thrust_body=(0.0, 0.05, -0.33))
        time.sleep(0.05)
        rig.put_att(q_wxyz=(1.0005, 0.0, 0.0, 0.0), thrust=0.34)  # within tolerance: normalised, sent
        # position setpoints
        rig.pos_pub.put(PositionSetpoint(t_us=now_us(), x_ned_m=1.0, y_ned_m=2.0, z_ned_m=-5.0, yaw_rad=0.5))
        rig.pos_pub.put(PositionSetpoint(t_us=now_us(), x_ned_m=nan, y_ned_m=0.0, z_ned_m=-5.0))
        rig.pos_pub.put(PositionSetpoint(t_us=now_us(), x_ned_m=0.0, y_ned_m=0.0, z_ned_m=-4.0, vz_ned_m_s=-1.0))
        rig.c.session.put(rig.c.key(keys.POSITION_SETPOINT), b"\x01\x02")

        def done():
            st = rig.status()
            return st is not None and sum(st.setpoint_rejections.values()) - sum(base_rej.values()) >= 19 and st

        st = wait_until(done, 10, "all rejections counted")
        time.sleep(0.3)
        # on the MAVLink side: exactly the good attitude setpoints, each once, in order
        sat = rig.sat()
        thrusts = [round(r.fields["thrust"], 4) for r in sat]
        assert thrusts == [0.31, 0.32, 0.33, 0.34], thrusts
        for r in sat:
            f = r.fields
            assert all(math.isfinite(v) for v in (*f["q"], f["thrust"], *f["thrust_body"]))
            assert abs(math.sqrt(sum(c * c for c in f["q"])) - 1.0) < 1e-6
            assert 0.0 <= f["thrust"] <= 1.0 and f["target_system"] == 1 and f["target_component"] == 1
        assert [r.fields["type_mask"] for r in sat] == [7, 7, 39, 7]
        assert sat[2].fields["thrust_body"] == pytest.approx((0.0, 0.05, -0.33), abs=1e-6)
        pos = rig.peer.records("SET_POSITION_TARGET_LOCAL_NED")
        assert len(pos) == 2
        assert (pos[0].msg.coordinate_frame, pos[0].msg.type_mask) == (1, 2552)
        assert (pos[0].msg.x, pos[0].msg.y, pos[0].msg.z, pos[0].msg.yaw) == pytest.approx((1.0, 2.0, -5.0, 0.5))
        assert pos[1].msg.type_mask == 2552 & ~32 and pos[1].msg.vz == pytest.approx(-1.0)
        # and every refusal is counted by reason in the status
        rej = {k: v - base_rej.get(k, 0) for k, v in st.setpoint_rejections.items()}
        assert rej == {"non_finite": 4, "thrust_range": 2, "quaternion_norm": 1, "thrust_missing": 1,
                       "thrust_ambiguous": 1, "thrust_body_range": 2, "thrust_body_direction": 1, "stale": 2,
                       "future": 1, "malformed": 3, "duplicate": 1}, rej
        assert st.setpoints_forwarded >= 6


def test_killing_the_setpoint_publisher_stops_set_attitude_target_within_the_deadline():
    with Rig() as rig:
        rig.wait_link(True)
        pub = ServiceProcess.module("services.px4_bridge.setpoint_source", "--rate-hz", "50", "--thrust", "0.2",
                                    env=rig.env)
        try:
            wait_until(lambda: len(rig.sat()) >= 50, 20, "50 SET_ATTITUDE_TARGET from the publisher process")
            recent = [r.t for r in rig.sat()[-20:]]
            assert (recent[-1] - recent[0]) / 19 < 0.1  # streaming at ~50 Hz
            t_kill = time.monotonic()  # the publisher stamps nothing after this
            pub.proc.send_signal(signal.SIGKILL)
            pub.proc.wait(5)
            time.sleep(1.5)
        finally:
            pub.kill()
        sat = rig.sat()
        after = [r.t - t_kill for r in sat if r.t > t_kill]
        # whatever was in flight is either sent at once or, older than the 100 ms deadline, refused:
        # nothing arrives later than the deadline + a margin for delivery and for this process to
        # record the datagram on a loaded 2-core machine (a repeating bridge would go on for seconds)
        assert not after or max(after) <= 0.1 + 0.35, after
        n = len(rig.sat())
        time.sleep(1.0)
        assert len(rig.sat()) == n  # nothing repeats the last setpoint to keep offboard alive


def test_link_loss_and_reconnect_including_a_restarted_autopilot():
    with Rig("--link-timeout-s", "3.0") as rig:
        rig.wait_link(True)
        p = rig.peer
        wait_until(lambda: p.rates["HIGHRES_IMU"] == 250.0, 10, "stream rates requested")
        p.paused = True
        t0 = time.monotonic()
        st = rig.wait_link(False, timeout_s=10)
        took = time.monotonic() - t0
        assert 2.5 <= took <= 6.0, took
        assert st.link.last_heartbeat_age_s >= 3.0
        wait_until(lambda: rig.health.snapshot()[-1].state == "degraded", 5, "health degraded")
        # setpoints while the link is down are not sent
        rig.put_att(thrust=0.2)
        r = rig.cmd("arm", timeout_s=1.0)
        assert not r.ok and "link to PX4 is down" in r.message and r.attempts == 0
        p.rates["HIGHRES_IMU"] = 50.0  # as after a PX4 restart
        p.clear()
        p.paused = False
        st = rig.wait_link(True, timeout_s=10)
        assert st.link.reconnects == 1
        wait_until(lambda: p.rates["HIGHRES_IMU"] == 250.0, 10, "stream rates requested again")
        assert wait_until(lambda: rig.status().setpoint_rejections.get("link_down", 0) >= 1, 5, "link_down counted")
        # the autopilot process restarts on a new source port: the bridge, pinned to the old
        # address, follows it once the old one is lost (link timeout) and the new one's heartbeat
        # comes (1 Hz)
        p.stop()
        t_restart = time.monotonic()
        rig.peer = Px4Peer(rig.bridge_port).start()
        wait_until(lambda: (s := rig.status()) is not None and s.link_up and s.link.reconnects == 2, 10,
                   "link back with the new autopilot")
        assert time.monotonic() - t_restart <= 3.0 + 1.0 + 1.5
        r = rig.cmd("set_mode", mode="HOLD", timeout_s=5.0)
        assert r.ok, r.message
        assert rig.peer.records("COMMAND_LONG")


def test_gcs_forwarding_both_ways_without_setpoints():
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(0.2)
    try:
        with Rig("--gcs-forward", f"udpout:127.0.0.1:{gcs.getsockname()[1]}") as rig:
            rig.wait_link(True)
            parser = mav.MAVLink(None, 255, 190)
            seen: dict[str, int] = {}
            bridge_addr = None
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline and not (seen.get("HEARTBEAT") and seen.get("HIGHRES_IMU")):
                try:
                    data, bridge_addr = gcs.recvfrom(65535)
                except TimeoutError:
                    continue
                for m in parser.parse_buffer(data) or []:
                    if m._header.srcSystem == 1:
                        seen[m.get_type()] = seen.get(m.get_type(), 0) + 1
            assert seen.get("HEARTBEAT") and seen.get("HIGHRES_IMU"), seen
            qgc = mav.MAVLink(None, 255, 190)
            cmd = qgc.command_long_encode(1, 1, 176, 0, 1, 4, 3, 0, 0, 0, 0).pack(qgc)
            sp = mav.pack_set_attitude_target(qgc, 0, 1, 1, 7, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.9)
            for buf in (cmd, sp):
                gcs.sendto(buf, bridge_addr)
            wait_until(lambda: [r for r in rig.peer.records("COMMAND_LONG") if r.msg._header.srcSystem == 255], 5,
                       "the GCS command at the autopilot")
            time.sleep(0.3)
            assert not [r for r in rig.sat() if r.msg._header.srcSystem == 255]
            health = wait_until(lambda: [h for h in rig.health.snapshot()
                                         if h.counters.get("gcs_setpoints_dropped", 0) >= 1], 5, "drop counted")
            assert health[-1].counters["gcs_forwarded_out"] > 0
    finally:
        gcs.close()


def test_sih_ground_truth_relative_to_sihs_origin_and_gps_on_pxs_clock():
    with Rig(sih=True) as rig:
        rig.wait_link(True)
        g = rig.got
        truth = wait_until(lambda: len(g["px4_ground_truth"]) > 20 and g["px4_ground_truth"].snapshot(), 15,
                           "ground truth on px4/ground_truth")
        # the origin came from SIH's parameters, read once
        reads = [r.msg.param_id for r in rig.peer.records("PARAM_REQUEST_READ")]
        reads = [x if isinstance(x, str) else x.decode() for x in reads]
        assert {"SIH_LOC_LAT0", "SIH_LOC_LON0", "SIH_LOC_H0"} <= set(reads)
        assert reads.count("SIH_LOC_LAT0") == 1
        t = truth[-1]
        assert isinstance(t, GroundTruth)
        assert t.position_ned_m == pytest.approx(rig.peer.truth_ned, abs=0.03)
        assert t.velocity_ned_m_s == pytest.approx((0.5, -0.2, -0.1))
        assert t.q_wxyz == pytest.approx((0.8, 0.0, 0.0, -0.6))  # sent with w < 0: the same rotation, w >= 0
        assert not t.on_ground
        # PX4 leaves time_usec 0: stamped with PX4's clock at reception
        imu = g["imu"].snapshot()
        for m in (t, g["gps"].snapshot()[-1]):
            near = _nearest_imu(imu, m.rx_us)
            assert m.t_us > 0 and abs((m.t_us - near.t_us) - (m.rx_us - near.rx_us)) < 50_000, (m, near)
        health = wait_until(lambda: [h for h in rig.health.snapshot() if h.counters.get("truth_published", 0) > 0
                                     and h.counters.get("gps_published", 0) > 0], 5, "counters")
        assert health[-1].counters["truth_published"] > 0


def test_commands_are_confirmed_by_a_requested_heartbeat_before_the_next_periodic_one():
    with Rig() as rig:
        rig.wait_link(True)
        p = rig.peer
        time.sleep(1.0)  # let the stream requests finish

        def after_a_periodic_heartbeat() -> float:
            n = len([h for h in p.heartbeats_sent if h[1] == "periodic"])
            wait_until(lambda: len([h for h in p.heartbeats_sent if h[1] == "periodic"]) > n, 3,
                       "a periodic heartbeat")
            return [t for t, why in p.heartbeats_sent if why == "periodic"][-1]

        for command, kw in (("set_mode", {"mode": "OFFBOARD"}), ("set_mode", {"mode": "HOLD"}), ("arm", {}),
                            ("disarm", {})):
            t_hb = after_a_periodic_heartbeat()
            p.clear()
            r = rig.cmd(command, **kw)
            t_done = time.monotonic()
            assert r.ok and "heartbeat confirms" in r.message, r.message
            assert r.attempts == 1
            t_next = t_hb + 1.0  # the peer's next periodic heartbeat
            assert t_done < t_next, (command, t_done - t_hb)
            # the bridge asked for it: MAV_CMD_REQUEST_MESSAGE(HEARTBEAT), answered by a heartbeat
            requests = [x for x in p.records("COMMAND_LONG") if x.msg.command == mav.MAV_CMD_REQUEST_MESSAGE]
            assert requests and all(int(x.msg.param1) == mav.MSG_HEARTBEAT for x in requests)
            assert all((x.msg.target_system, x.msg.target_component) == (1, 1) for x in requests)
            assert any(why == "requested" and t < t_done for t, why in p.heartbeats_sent)
            sent = len(requests)
            time.sleep(0.3)
            assert len([x for x in p.records("COMMAND_LONG") if x.msg.command == mav.MAV_CMD_REQUEST_MESSAGE]) == sent
        assert not p.armed
        # an autopilot that ignores the requests: the command waits for the periodic heartbeat
        p.silent_commands = {mav.MAV_CMD_REQUEST_MESSAGE}
        t_hb = after_a_periodic_heartbeat()
        r = rig.cmd("arm")
        assert r.ok and "heartbeat confirms armed" in r.message, r.message
        assert time.monotonic() >= t_hb + 1.0 - 0.05


def test_px4_messages_pymavlink_cannot_decode_count_no_false_sequence_gaps():
    # PX4 sends messages of its development dialect (EVENT, CURRENT_MODE, ...) that common.xml lacks:
    # they spend sequence numbers, so skipping them would count a gap for each
    with Rig(undecoded_hz=25.0) as rig:
        rig.wait_link(True)
        p = rig.peer
        wait_until(lambda: p.undecoded_sent >= 75, 15, "undecoded frames sent")
        health = wait_until(lambda: [h for h in rig.health.snapshot() if h.counters.get("undecoded_messages", 0) >= 50],
                            10, "undecoded messages counted")
        st = rig.status()
        assert st.link.seq_gaps == 0, st.link
        assert health[-1].counters["seq_gaps"] == 0
        assert health[-1].counters["unknown_messages"] >= health[-1].counters["undecoded_messages"] >= 50
        assert st.link.received > p.undecoded_sent  # the decoded ones and the undecoded
