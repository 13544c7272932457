"""The bridge against the project's sim (services/sim: emulated PX4 over the SITL API link), both
as real processes: streams, arm/mode/land with PX4's refusals and reasons, setpoints that reach
the autopilot (and bad ones that do not), PX4's offboard-loss failsafe when the setpoint
publisher dies, link loss (the sim frozen with SIGSTOP) and a restarted autopilot."""

from __future__ import annotations

import signal
import time

import pytest

from harness.processes import (
    Collector,
    ServiceProcess,
    client,
    free_port_base,
    free_udp_port,
    stack_env,
    wait_until,
)
from schemas import keys
from schemas.messages import (
    AttitudeSetpoint,
    BaroAltitude,
    ImuSample,
    LocalPosition,
    Px4Attitude,
    VehicleCommandRequest,
)
from services.runtime import now_us


class SimRig:
    def __init__(self, boot_delay_s: float = 0.0, bridge_args: tuple[str, ...] = (),
                 sim_args: tuple[str, ...] = ()) -> None:
        self.base = free_port_base()
        self.sim_port, self.bridge_port = free_udp_port(), free_udp_port()
        self.env = stack_env(self.base)
        self.boot_delay_s = boot_delay_s
        self.sim_args = sim_args
        self.bridge = ServiceProcess.module("services.px4_bridge", "--mavlink", f"udpin:127.0.0.1:{self.bridge_port}",
                                            *bridge_args, env=self.env)
        try:
            self.sim = self.start_sim()
            self.c = client(self.base)
            self.c.__enter__()
        except BaseException:
            self.bridge.stop()
            raise
        self.got: dict[str, Collector] = {}
        for t in (keys.IMU, keys.BARO, keys.LOCAL_POSITION, keys.ATTITUDE, keys.VEHICLE_STATUS, keys.STATUSTEXT):
            self.got[t.name] = Collector()
            self.c.subscribe(t, self.got[t.name])
        self.sim_health = Collector()
        self.c.subscribe(keys.SERVICE_STATUS, self.sim_health, key=keys.health_key("1", "sim"))
        self.att_pub = self.c.publisher(keys.ATTITUDE_SETPOINT)

    def start_sim(self) -> ServiceProcess:
        return ServiceProcess.module(
            "services.sim", "--mavlink-bind-host", "127.0.0.1", "--mavlink-bind-port", str(self.sim_port),
            "--mavlink-target-port", str(self.bridge_port), "--boot-arming-delay-s", str(self.boot_delay_s),
            "--seed", "1", *self.sim_args, env=self.env)

    def __enter__(self) -> SimRig:
        return self

    def __exit__(self, exc_type, *exc) -> None:
        outs = (self.bridge.output(), self.sim.output())
        try:
            self.c.close()
        finally:
            try:
                self.sim.stop()
            finally:
                self.bridge.stop()
        if exc_type is not None:
            print("---- bridge output ----\n" + outs[0][-5000:])
            print("---- sim output ----\n" + outs[1][-3000:])

    def status(self):
        items = self.got["vehicle_status"].snapshot()
        return items[-1] if items else None

    def wait_status(self, pred, timeout_s: float, what: str):
        return wait_until(lambda: (s := self.status()) is not None and pred(s) and s, timeout_s, what)

    def cmd(self, command: str, **kw):
        req = VehicleCommandRequest(command=command, **kw)
        return self.c.query(keys.VEHICLE_COMMAND, req, timeout_s=req.timeout_s + 5.0)

    def sim_counter(self, name: str) -> float:
        h = self.sim_health.snapshot()
        return h[-1].counters.get(name, 0) if h else 0


@pytest.mark.timeout(120)
def test_streams_commands_and_refusals_against_the_sim():
    boot_delay_s = 8.0
    with SimRig(boot_delay_s=boot_delay_s) as rig:
        st = rig.wait_status(lambda s: s.link_up, 30, "link up with the sim")
        assert st.nav_state_name == "AUTO_LOITER" and not st.armed  # no RC: the vehicle starts in Hold
        # arming during the estimator warm-up is refused with PX4's reason
        r = rig.cmd("arm")
        assert not r.ok and r.result > 0, r.message
        assert any("Preflight Fail" in t for t in r.status_texts), r
        assert "Preflight Fail: heading estimate not stable" in r.message

        # every stream, typed, on its key; IMU at the rate the bridge asked for
        g = rig.got
        wait_until(lambda: all(len(g[k]) > 5 for k in ("imu", "baro", "local_position", "attitude")), 15,
                   "IMU, baro, local position and attitude")
        rig.wait_status(lambda s: s.link.rates_hz.get("HIGHRES_IMU", 0) > 150, 15, "HIGHRES_IMU ~250 Hz")
        imu = g["imu"].snapshot()[-1]
        assert isinstance(imu, ImuSample) and -10.5 < imu.accel_m_s2[2] < -9.0 and imu.rx_us > 0
        assert 0.002 < imu.accel_dt_s < 0.01
        assert isinstance(g["baro"].snapshot()[-1], BaroAltitude)
        assert isinstance(g["local_position"].snapshot()[-1], LocalPosition)
        assert isinstance(g["attitude"].snapshot()[-1], Px4Attitude)
        assert rig.status().landed_state_name == "ON_GROUND"

        # disarmed: OFFBOARD is accepted without a signal (rule 1), and the heartbeat confirms it
        r = rig.cmd("set_mode", mode="OFFBOARD")
        assert r.ok and r.acks[-1] == 0 and "confirms OFFBOARD" in r.message, r.message
        # past the warm-up, by the autopilot's own clock (IMU t_us is its boot time)
        wait_until(lambda: g["imu"].snapshot()[-1].t_us > (boot_delay_s + 0.3) * 1e6, 30, "the sim past its warm-up")
        # the autopilot says up front that it would not arm (SYS_STATUS PREARM_CHECK), and indeed:
        # arming in OFFBOARD without the signal is TEMPORARILY_REJECTED with the reason (rule 2)
        rig.wait_status(lambda s: s.prearm_ok is False, 5, "prearm_ok False")
        r = rig.cmd("arm")
        assert not r.ok and r.result_name == "TEMPORARILY_REJECTED", r.message
        assert "Arming denied: Resolve system health failures first" in r.message

        # stream a setpoint (props spinning, below hover: stays on the ground), then arm (rule 5)
        before = rig.sim_counter("rx_SET_ATTITUDE_TARGET")
        armed = None
        t_end = time.monotonic() + 20
        n = 0
        while time.monotonic() < t_end and armed is None:
            rig.att_pub.put(AttitudeSetpoint(t_us=now_us(), q_wxyz=(1.0, 0.0, 0.0, 0.0), thrust=0.2))
            n += 1
            if n == 25:
                armed = rig.cmd("arm", timeout_s=4.0)
            time.sleep(0.04)
        assert armed is not None and armed.ok, armed.message if armed else "not attempted"
        assert "Armed by external command" in armed.status_texts
        rig.wait_status(lambda s: s.prearm_ok is True, 5, "prearm_ok True with the offboard signal")
        rig.wait_status(lambda s: s.armed and s.nav_state_name == "OFFBOARD", 5, "armed in OFFBOARD")
        wait_until(lambda: rig.sim_counter("rx_SET_ATTITUDE_TARGET") > before, 5, "setpoints counted by the sim")

        # land: accepted, AUTO_LAND confirmed by the heartbeat
        r = rig.cmd("land")
        assert r.ok and "AUTO_LAND" in r.message, r.message
        rig.wait_status(lambda s: s.nav_state_name == "AUTO_LAND", 5, "AUTO_LAND")
        r = rig.cmd("set_mode", mode="NOT_A_MODE")
        assert not r.ok and "unknown mode" in r.message


@pytest.mark.timeout(120)
def test_bad_setpoints_do_not_reach_the_sim_and_publisher_death_fires_px4s_failsafe():
    with SimRig(boot_delay_s=0.0) as rig:
        rig.wait_status(lambda s: s.link_up, 30, "link up with the sim")
        # matched publisher first (probe until the sim counts one)
        wait_until(lambda: (rig.att_pub.put(AttitudeSetpoint(t_us=now_us(), q_wxyz=(1, 0, 0, 0), thrust=0.1)),
                            rig.sim_counter("rx_SET_ATTITUDE_TARGET") > 0)[1], 20, "a setpoint at the sim")
        time.sleep(1.5)
        n0 = rig.sim_counter("rx_SET_ATTITUDE_TARGET")
        nan = float("nan")
        for kw in ({"q_wxyz": (nan, 0, 0, 0), "thrust": 0.1}, {"q_wxyz": (1, 0, 0, 0), "thrust": 3.0},
                   {"q_wxyz": (2, 0, 0, 0), "thrust": 0.1}, {"q_wxyz": (1, 0, 0, 0), "thrust": 0.1, "t_us": 1}):
            kw.setdefault("t_us", now_us())
            rig.att_pub.put(AttitudeSetpoint(**kw))
        rig.c.session.put(rig.c.key(keys.ATTITUDE_SETPOINT), b"garbage")
        time.sleep(2.5)  # two sim health periods
        assert rig.sim_counter("rx_SET_ATTITUDE_TARGET") == n0
        rej = rig.status().setpoint_rejections
        assert rej.get("non_finite", 0) >= 1 and rej.get("thrust_range", 0) >= 1 and rej.get("stale", 0) >= 1
        assert rej.get("quaternion_norm", 0) >= 1 and rej.get("malformed", 0) >= 1

        # a real publisher process streams; OFFBOARD + arm; then it is SIGKILLed
        pub = ServiceProcess.module("services.px4_bridge.setpoint_source", "--rate-hz", "50", "--thrust", "0.2",
                                    env=rig.env)
        try:
            wait_until(lambda: rig.sim_counter("rx_SET_ATTITUDE_TARGET") > n0 + 50, 20, "the publisher's setpoints")
            assert rig.cmd("set_mode", mode="OFFBOARD").ok
            r = rig.cmd("arm")
            assert r.ok, r.message
            rig.wait_status(lambda s: s.armed and s.nav_state_name == "OFFBOARD", 5, "armed in OFFBOARD")
            pub.proc.send_signal(signal.SIGKILL)
            pub.proc.wait(5)
            t_kill = time.monotonic()
        finally:
            pub.kill()
        # the bridge does not keep offboard alive: PX4's offboard-loss failsafe fires after COM_OF_LOSS_T
        st = rig.wait_status(lambda s: s.failsafe or s.nav_state_name != "OFFBOARD", 10, "the offboard-loss failsafe")
        took = time.monotonic() - t_kill
        assert 0.7 <= took <= 5.0, took
        wait_until(lambda: any("Failsafe activated" in t.text for t in rig.got["statustext"].snapshot()), 5,
                   "'Failsafe activated' from the autopilot")
        assert st.link_up


@pytest.mark.timeout(120)
def test_link_loss_and_reconnect_with_the_sim():
    with SimRig(boot_delay_s=0.0) as rig:
        rig.wait_status(lambda s: s.link_up, 30, "link up with the sim")
        rig.wait_status(lambda s: s.link.rates_hz.get("HIGHRES_IMU", 0) > 150, 15, "HIGHRES_IMU ~250 Hz")
        rig.sim.signal(signal.SIGSTOP)  # the autopilot freezes: no heartbeat
        try:
            t0 = time.monotonic()
            rig.wait_status(lambda s: not s.link_up, 10, "link lost")
            assert 2.5 <= time.monotonic() - t0 <= 6.0
        finally:
            rig.sim.signal(signal.SIGCONT)
        st = rig.wait_status(lambda s: s.link_up, 15, "link back")
        assert st.link.reconnects == 1
        # the autopilot restarts (a new process, streams back at their defaults): the bridge
        # reconnects and asks for its stream rates again
        rig.sim.stop()
        rig.wait_status(lambda s: not s.link_up, 10, "link lost after the sim stopped")
        rig.sim = rig.start_sim()
        rig.wait_status(lambda s: s.link_up and s.link.reconnects == 2, 30, "link back with the new sim")
        rig.wait_status(lambda s: s.link.rates_hz.get("HIGHRES_IMU", 0) > 150, 15, "HIGHRES_IMU ~250 Hz again")
        r = rig.cmd("set_mode", mode="POSCTL")
        # the new autopilot answers (not a timeout of the old link): POSCTL is available on the ground
        assert r.ok and r.result == 0, r


@pytest.mark.timeout(120)
def test_heartbeats_spoofing_the_autopilot_from_another_port_are_dropped_and_counted():
    import socket

    from pymavlink.dialects.v20 import common as mavlink2

    with SimRig(boot_delay_s=0.0) as rig:
        bridge_health = Collector()
        rig.c.subscribe(keys.SERVICE_STATUS, bridge_health, key=keys.health_key("1", "px4_bridge"))
        rig.wait_status(lambda s: s.link_up, 30, "link up with the sim")
        spoofer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        spoofer.bind(("127.0.0.1", 0))
        spoofer.settimeout(0.01)
        mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)  # the sim's (PX4's) own ids
        heard = 0
        for _ in range(100):
            hb = mav.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, 0, 0,
                                      mavlink2.MAV_STATE_STANDBY)
            spoofer.sendto(hb.pack(mav), ("127.0.0.1", rig.bridge_port))
            try:
                while spoofer.recv(65535):
                    heard += 1
            except TimeoutError:
                pass
            time.sleep(0.02)
        # the bridge kept talking to the real autopilot: not one datagram went to the spoofer
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            try:
                heard += bool(spoofer.recv(65535))
            except TimeoutError:
                pass
        assert heard == 0
        wait_until(lambda: (h := bridge_health.snapshot()) and h[-1].counters.get("foreign_datagrams", 0) >= 100,
                   5, "the spoofed datagrams counted")
        assert rig.status().link_up
        assert "datagrams from ('127.0.0.1'" in rig.bridge.output()
        rig.wait_status(lambda s: s.link.rates_hz.get("HIGHRES_IMU", 0) > 150, 5, "the sim's stream still in")


@pytest.mark.timeout(120)
def test_mavlink_signing_signed_both_ends_and_nothing_unsigned_or_wrongly_signed_taken(tmp_path):
    import socket

    from pymavlink.dialects.v20 import common as mavlink2

    key, other = tmp_path / "key", tmp_path / "other"
    key.write_text("correct horse battery staple\n")
    other.write_text("a" * 64)  # 64 hex digits: the secret itself
    signed = ("--mavlink-signing-key", str(key))
    # 1. both ends sign: the link comes up, streams flow, a command gets PX4's answer
    with SimRig(bridge_args=signed, sim_args=signed) as rig:
        rig.wait_status(lambda s: s.link_up, 30, "link up, signed")
        rig.wait_status(lambda s: s.link.rates_hz.get("HIGHRES_IMU", 0) > 150, 10, "the signed stream")
        res = rig.cmd("get_param", param_name="COM_OF_LOSS_T")
        assert res.ok and res.param_value == pytest.approx(1.0), res
        # an unsigned arm command from anyone else on the network is dropped by the autopilot
        stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        m = mavlink2.MAVLink(None, srcSystem=245, srcComponent=190)
        for _ in range(20):
            arm = m.command_long_encode(1, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 21196, 0, 0, 0, 0, 0)
            stranger.sendto(arm.pack(m), ("127.0.0.1", rig.sim_port))
        stranger.close()
        wait_until(lambda: rig.sim_counter("signature_rejected") >= 20, 5, "the unsigned commands dropped")
        time.sleep(1.5)
        assert not rig.status().armed
    # 2. the bridge holds another secret: nothing of the autopilot's is taken, and it says why
    with SimRig(bridge_args=("--mavlink-signing-key", str(other)), sim_args=signed) as rig:
        bridge_health = Collector()
        rig.c.subscribe(keys.SERVICE_STATUS, bridge_health, key=keys.health_key("1", "px4_bridge"))
        wait_until(lambda: (h := bridge_health.snapshot()) and h[-1].counters.get("signature_rejected", 0) > 100,
                   20, "the autopilot's messages refused")
        assert rig.status() is None or not rig.status().link_up
        assert rig.got["imu"].snapshot() == []
        assert "missing or wrong signature dropped" in rig.bridge.output()
