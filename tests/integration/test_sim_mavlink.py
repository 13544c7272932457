"""The sim as its own process, driven by a PLAIN pymavlink client over real UDP (not the project's
bridge): PX4's link, commander rules, failsafe, landing, parameters and robustness."""

from __future__ import annotations

import struct
import threading
import time

import pytest
from pymavlink import mavutil

from harness.processes import Collector, ServiceProcess, client, free_port_base, free_udp_port, stack_env, wait_until
from schemas import keys

GCS, ONBOARD = 6, 18


ACCEPTED, TEMPORARILY_REJECTED = 0, 1


HOLD_MODE, OFFBOARD_MODE, RTL_MODE, POSCTL_MODE = 0x03040000, 0x00060000, 0x05040000, 0x00030000


ARM_DENIED = "Arming denied: Resolve system health failures first"


class MavClient:
    """A plain pymavlink peer on the sim's target port; keeps every message with its arrival time."""

    def __init__(self, bind_port: int, target_port: int, hb_type: int = GCS) -> None:
        self.dest = ("127.0.0.1", bind_port)
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{target_port}", source_system=255,
                                               source_component=190, dialect="common")
        self.mav = self.conn.mav
        self.hb_type = hb_type
        self.msgs: list[tuple[float, object]] = []
        self.lock = threading.Lock()
        self.send_lock = threading.Lock()
        self.stop = threading.Event()
        self.stream: tuple | None = None  # (kind, args) streamed at 20 Hz while set
        self.last_setpoint_mono = 0.0
        self.threads = [threading.Thread(target=self._rx, daemon=True),
                        threading.Thread(target=self._tx, daemon=True)]
        for t in self.threads:
            t.start()

    def close(self) -> None:
        self.stop.set()
        for t in self.threads:
            t.join(2)
        self.conn.close()

    def send(self, msg) -> None:
        with self.send_lock:
            buf = msg.pack(self.mav)
            self.mav.seq = (self.mav.seq + 1) % 256
            self.conn.port.sendto(buf, self.dest)

    def send_raw(self, data: bytes) -> None:
        self.conn.port.sendto(data, self.dest)

    def _rx(self) -> None:
        while not self.stop.is_set():
            try:
                m = self.conn.recv_match(blocking=True, timeout=0.1)
            except Exception:
                continue
            if m is not None:
                with self.lock:
                    self.msgs.append((time.monotonic(), m))

    def _tx(self) -> None:
        next_hb = 0.0
        while not self.stop.is_set():
            now = time.monotonic()
            if now >= next_hb and self.hb_type is not None:
                self.send(self.mav.heartbeat_encode(self.hb_type, 8, 0, 0, 0, 3))
                next_hb = now + 1.0
            st = self.stream
            if st is not None:
                self.send(self.setpoint(*st))
                self.last_setpoint_mono = time.monotonic()
            time.sleep(0.05)

    def setpoint(self, kind: str, value: float):
        if kind == "attitude":  # identity attitude, collective thrust, body rates ignored
            return self.mav.set_attitude_target_encode(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, value)
        return self.mav.set_position_target_local_ned_encode(0, 1, 1, 1, 2552, 0, 0, value, 0, 0, 0, 0, 0, 0, 0, 0)

    def of(self, mtype: str, since: float = 0.0) -> list:
        with self.lock:
            return [m for t, m in self.msgs if t >= since and m.get_type() == mtype]

    def texts(self, since: float = 0.0) -> list[str]:
        return [m.text for m in self.of("STATUSTEXT", since)]

    def wait(self, mtype: str, pred=lambda m: True, since: float = 0.0, timeout_s: float = 10.0):
        def find():
            for m in self.of(mtype, since):
                if pred(m):
                    return m
            return None

        return wait_until(find, timeout_s, f"{mtype} matching")

    def command(self, cmd: int, *params: float, n_acks: int = 1, timeout_s: float = 8.0) -> list[int]:
        p = list(params) + [0.0] * (7 - len(params))
        since = time.monotonic()
        self.send(self.mav.command_long_encode(1, 1, cmd, 0, *p))
        wait_until(lambda: len([a for a in self.of("COMMAND_ACK", since) if a.command == cmd]) >= n_acks,
                   timeout_s, f"{n_acks} acks for command {cmd}")
        time.sleep(0.2)  # let any further ack and the STATUSTEXT arrive
        return [a.result for a in self.of("COMMAND_ACK", since) if a.command == cmd]

    def heartbeat_after(self, since: float, timeout_s: float = 5.0):
        return self.wait("HEARTBEAT", since=since, timeout_s=timeout_s)


@pytest.fixture
def sim_factory():
    started = []

    def start(*extra: str, hb_type: int | None = GCS, boot_delay: str | None = "0.3"):
        base, bind, tgt = free_port_base(), free_udp_port(), free_udp_port()
        args = ["--mavlink-bind-port", str(bind), "--mavlink-target-port", str(tgt), *extra]
        if boot_delay is not None:
            args += ["--boot-arming-delay-s", boot_delay]
        proc = ServiceProcess.module("services.sim", *args, env=stack_env(base))
        mc = MavClient(bind, tgt, hb_type=hb_type)
        started.append((proc, mc))
        try:
            mc.wait("HEARTBEAT", timeout_s=30)
        except AssertionError:
            raise AssertionError("sim never sent a heartbeat:\n" + proc.output()) from None
        if hb_type is not None:  # the first one may have gone out before the sim had bound its port
            mc.send(mc.mav.heartbeat_encode(hb_type, 8, 0, 0, 0, 3))
            time.sleep(0.2)
        return proc, mc, base

    yield start
    for proc, mc in started:
        mc.close()
        rc = proc.stop()
        assert rc == 0, proc.output()


PREARM_CHECK = 0x10000000


def test_boot_identity_streams_and_default_arming_window(sim_factory):
    _proc, mc, _ = sim_factory(boot_delay=None)  # default 5 s
    t_start = time.monotonic()
    hb = mc.wait("HEARTBEAT")
    assert (hb.type, hb.autopilot, hb.get_srcSystem(), hb.get_srcComponent()) == (2, 12, 1, 1)
    assert hb.custom_mode == HOLD_MODE and hb.base_mode == 0x1D  # AUTO.LOITER (Hold), disarmed
    assert hb.get_msgbuf()[0] == 0xFD  # MAVLink v2 framing
    # refused during the first seconds with PX4's reason
    assert mc.command(400, 1) == [TEMPORARILY_REJECTED]
    assert "Preflight Fail: heading estimate not stable" in mc.texts()
    # the PX4 streams arrive
    for name in ("ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "ALTITUDE", "EXTENDED_SYS_STATE",
                 "SYS_STATUS", "HIGHRES_IMU"):
        mc.wait(name)
    imu = mc.of("HIGHRES_IMU")[-1]
    assert imu.zacc == pytest.approx(-9.81, abs=0.3) and imu.fields_updated & 0x3F == 0x3F
    assert any(m.fields_updated == 6719 for m in mc.of("HIGHRES_IMU"))  # baro fields, as PX4 at rest
    assert mc.of("EXTENDED_SYS_STATE")[-1].landed_state == 1
    # accepted once the estimator is "ready" (~5 s after boot)
    wait_until(lambda: time.monotonic() - t_start > 5.5, 10, "boot window")
    assert mc.command(400, 1) == [ACCEPTED]
    assert "Armed by external command" in mc.texts()
    since = time.monotonic()
    hb = mc.wait("HEARTBEAT", pred=lambda m: m.base_mode & 0x80, since=since)
    assert hb.custom_mode == HOLD_MODE


def test_commander_refusals_two_acks_and_statustext_chunks(sim_factory):
    _proc, mc, _ = sim_factory()
    time.sleep(0.5)
    # disarmed: OFFBOARD always accepted; DO_SET_MODE answers twice
    assert mc.command(176, 1, 6, 0, n_acks=2) == [ACCEPTED, ACCEPTED]
    mc.wait("HEARTBEAT", pred=lambda m: m.custom_mode == OFFBOARD_MODE)
    # arming in OFFBOARD without the signal
    since = time.monotonic()
    assert mc.command(400, 1) == [TEMPORARILY_REJECTED]
    assert mc.texts(since) == ["Arming denied: Resolve system health failures first"[:50], "t"]
    chunks = mc.of("STATUSTEXT", since)
    assert [c.chunk_seq for c in chunks] == [0, 1] and chunks[0].id == chunks[1].id
    # arming in Hold on the ground
    assert mc.command(176, 1, 4, 3, n_acks=2) == [ACCEPTED, ACCEPTED]
    assert mc.command(400, 1) == [ACCEPTED]
    # armed, OFFBOARD without the signal: ACCEPTED then TEMPORARILY_REJECTED, mode stays
    since = time.monotonic()
    assert mc.command(176, 1, 6, 0, n_acks=2) == [ACCEPTED, TEMPORARILY_REJECTED]
    assert "Switching to Offboard is currently not available" in mc.texts(since)
    hb = mc.heartbeat_after(time.monotonic())
    assert hb.custom_mode == HOLD_MODE and hb.base_mode & 0x80
    # no RC: Position cannot run, so it is refused while armed
    assert mc.command(176, 1, 3, 0, n_acks=2) == [ACCEPTED, TEMPORARILY_REJECTED]
    assert mc.command(400, 0) == [ACCEPTED]  # disarm on the ground
    # disarmed, Position is accepted (UserModeIntention) and arming in it is refused (no RC)
    assert mc.command(176, 1, 3, 0, n_acks=2) == [ACCEPTED, ACCEPTED]
    mc.wait("HEARTBEAT", pred=lambda m: m.custom_mode == POSCTL_MODE and not m.base_mode & 0x80,
            since=time.monotonic())
    since = time.monotonic()
    assert mc.command(400, 1) == [TEMPORARILY_REJECTED]
    assert "".join(mc.texts(since)) == ARM_DENIED
    assert mc.command(31999, 1) == [3]  # unknown command: UNSUPPORTED


def test_statustext_only_for_gcs_heartbeats(sim_factory):
    _proc, mc, _ = sim_factory(hb_type=ONBOARD)
    time.sleep(1.5)
    assert mc.command(176, 1, 6, 0, n_acks=2) == [ACCEPTED, ACCEPTED]
    assert mc.command(400, 1) == [TEMPORARILY_REJECTED]
    time.sleep(0.5)
    assert mc.of("STATUSTEXT") == []  # an onboard controller hears no reasons
    mc.hb_type = GCS
    mc.send(mc.mav.heartbeat_encode(GCS, 8, 0, 0, 0, 3))
    # PX4 kept the reason it could not send (its mavlink_log queue) and delivers it now
    wait_until(lambda: "".join(mc.texts()) == ARM_DENIED, 5, "the queued reason")
    since = time.monotonic()
    assert mc.command(400, 1) == [TEMPORARILY_REJECTED]
    assert "".join(mc.texts(since)) == ARM_DENIED


@pytest.mark.timeout(90)
def test_stream_mode_arm_climbs_failsafe_return_land_disarm(sim_factory):
    _proc, mc, base = sim_factory()
    with client(base) as zc:
        truth = Collector()
        zc.subscribe(keys.GROUND_TRUTH, truth)
        # COM_DISARM_LAND shorter to keep the test quick (also exercises PARAM_SET)
        mc.send(mc.mav.param_set_encode(1, 1, b"COM_DISARM_LAND", 1.0, 9))
        mc.wait("PARAM_VALUE", pred=lambda m: m.param_id == "COM_DISARM_LAND" and m.param_value == 1.0)
        mc.send(mc.mav.param_set_encode(1, 1, b"MPC_LAND_SPEED", 1.5, 9))
        mc.wait("PARAM_VALUE", pred=lambda m: m.param_id == "MPC_LAND_SPEED" and m.param_value == 1.5)
        mc.send(mc.mav.command_long_encode(1, 1, 511, 0, 105, 4000, 0, 0, 0, 0, 0))
        # stream ~1 s at 20 Hz, then OFFBOARD, then ARM
        mc.stream = ("attitude", 0.72)
        time.sleep(1.0)
        assert mc.command(176, 1, 6, 0, n_acks=2) == [ACCEPTED, ACCEPTED]
        t_arm = time.monotonic()
        assert mc.command(400, 1) == [ACCEPTED]
        mc.wait("STATUSTEXT", pred=lambda m: m.text == "Takeoff detected", since=t_arm)
        assert "Armed by external command" in mc.texts(t_arm)
        lp = mc.wait("LOCAL_POSITION_NED", pred=lambda m: m.z < -2.5, since=t_arm, timeout_s=10)
        assert lp.vz < -1.0  # climbing
        hb = mc.heartbeat_after(time.monotonic())
        assert hb.base_mode == 0x91 and hb.custom_mode == OFFBOARD_MODE
        # ground truth on Zenoh: ~100 Hz, same clock as HIGHRES_IMU.time_usec
        wait_until(lambda: len(truth) > 50, 10, "ground truth")
        gt = truth.snapshot()[-1]
        imu_t = mc.of("HIGHRES_IMU")[-1].time_usec
        assert abs(gt.t_us - imu_t) < 500_000
        assert gt.position_ned_m[2] < -2.0 and gt.armed and gt.nav_state_name == "OFFBOARD"
        imu = mc.of("HIGHRES_IMU")  # one snapshot: the receiver thread keeps appending
        span = imu[-1].time_usec - imu[-50].time_usec
        assert 49 * 4000 <= span <= 60 * 4000  # 250 Hz on the sim clock (a lost datagram widens it)
        # stop the stream: failsafe after COM_OF_LOSS_T (1 s), then Return
        mc.stream = None
        time.sleep(0.1)
        t_last = mc.last_setpoint_mono
        fs = mc.wait("STATUSTEXT", pred=lambda m: m.text.startswith("Failsafe activated"), since=t_last, timeout_s=5)
        t_fs = next(t for t, m in mc.msgs if m is fs)
        assert 0.95 <= t_fs - t_last <= 3.0
        hb = mc.wait("HEARTBEAT", pred=lambda m: m.custom_mode == RTL_MODE, since=t_last, timeout_s=5)
        assert hb.base_mode & 0x80
        # Return: lands at home and disarms by itself
        mc.wait("STATUSTEXT", pred=lambda m: m.text == "Landing detected", since=t_last, timeout_s=40)
        mc.wait("STATUSTEXT", pred=lambda m: m.text == "Disarmed by landing", since=t_last, timeout_s=10)
        hb = mc.heartbeat_after(time.monotonic())
        assert not hb.base_mode & 0x80
        assert mc.of("EXTENDED_SYS_STATE")[-1].landed_state == 1
        assert truth.snapshot()[-1].on_ground


def test_params_timesync_message_interval(sim_factory):
    _proc, mc, _ = sim_factory()
    mc.send(mc.mav.param_request_read_encode(1, 1, b"COM_OF_LOSS_T", -1))
    pv = mc.wait("PARAM_VALUE", pred=lambda m: m.param_id == "COM_OF_LOSS_T")
    assert pv.param_value == pytest.approx(1.0) and pv.param_type == 9
    mc.send(mc.mav.param_request_read_encode(1, 1, b"NAV_RCL_ACT", -1))
    pv = mc.wait("PARAM_VALUE", pred=lambda m: m.param_id == "NAV_RCL_ACT")
    assert pv.param_type == 6 and struct.unpack("<i", struct.pack("<f", pv.param_value))[0] == 2  # byte-wise
    mc.send(mc.mav.param_set_encode(1, 1, b"COM_OF_LOSS_T", 0.5, 9))
    mc.wait("PARAM_VALUE", pred=lambda m: m.param_id == "COM_OF_LOSS_T" and m.param_value == pytest.approx(0.5))
    since = time.monotonic()
    mc.send(mc.mav.param_request_list_encode(1, 1))
    wait_until(lambda: len(mc.of("PARAM_VALUE", since)) >= mc.of("PARAM_VALUE", since)[0].param_count
               if mc.of("PARAM_VALUE", since) else False, 10, "all parameters")
    names = {m.param_id for m in mc.of("PARAM_VALUE", since)}
    assert {"COM_OF_LOSS_T", "COM_OBL_RC_ACT", "NAV_RCL_ACT", "COM_DISARM_LAND", "COM_DISARM_PRFLT",
            "MAV_FWDEXTSP"} <= names
    # TIMESYNC: answered with the request's ts1 and the sim clock in ns
    mc.send(mc.mav.timesync_encode(0, 123456789))
    ts = mc.wait("TIMESYNC", pred=lambda m: m.ts1 == 123456789 and m.tc1 != 0)
    imu_t = mc.wait("HIGHRES_IMU").time_usec
    assert abs(ts.tc1 / 1000 - imu_t) < 2_000_000
    # HIGHRES_IMU rate up to the IMU rate (250 Hz), not beyond
    for interval, lo, hi in ((4000, 200, 270), (1000, 200, 270), (20000, 40, 60)):
        assert mc.command(511, 105, interval) == [ACCEPTED]
        time.sleep(0.5)
        t0 = time.monotonic()
        time.sleep(2.0)
        n = len(mc.of("HIGHRES_IMU", t0))
        assert lo <= n / 2.0 <= hi, (interval, n)
    assert mc.command(511, 99999, 1000) == [2]  # not a stream: DENIED


def test_malformed_and_unknown_mavlink_ignored_and_counted(sim_factory):
    proc, mc, base = sim_factory()
    good = mc.mav.param_request_read_encode(1, 1, b"COM_OF_LOSS_T", -1).pack(mc.mav)
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    unknown_id = bytearray(good)
    unknown_id[7:10] = (54321).to_bytes(3, "little")  # valid framing, message id nobody knows
    for junk in (b"\x00\x01garbage" * 10, bytes(bad_crc), good[:7], bytes(unknown_id), b"\xfd" * 300, b""):
        mc.send_raw(junk)
    # still alive and answering
    mc.send(mc.mav.param_request_read_encode(1, 1, b"COM_OF_LOSS_T", -1))
    mc.wait("PARAM_VALUE", pred=lambda m: m.param_id == "COM_OF_LOSS_T")
    assert proc.alive()
    with client(base) as zc:
        health = Collector()
        zc.subscribe(keys.SERVICE_STATUS, health, key=keys.health_key("1", "sim"))
        st = wait_until(lambda: [h for h in health.snapshot() if h.counters.get("bad_data", 0) >= 2], 10,
                        "health with bad_data counted")[-1]
        assert st.state == "running"
        assert st.counters.get("unknown_messages", 0) + st.counters.get("bad_data", 0) >= 3
        assert st.counters.get("truncated", 0) >= 1


def test_prearm_bit_and_thrust_body_setpoints(sim_factory):
    """SYS_STATUS' pre-arm health bit says when PX4 would arm (after the boot window; in OFFBOARD
    only with the signal), and a THRUST_BODY_SET setpoint (the MAVLink 2 extension pymavlink's
    common.xml lacks) flies like the same collective thrust. Its quaternion is not normalised
    (|q| = 2): PX4 takes it anyway (the signal) and normalises it (the attitude)."""
    from services.px4.mavlink import pack_set_attitude_target

    _proc, mc, _ = sim_factory(boot_delay="2.0")
    mc.send(mc.mav.command_long_encode(1, 1, 511, 0, 1, 100_000, 0, 0, 0, 0, 0))  # SYS_STATUS at 10 Hz
    early = mc.wait("SYS_STATUS", timeout_s=5)
    assert early.onboard_control_sensors_present & PREARM_CHECK
    assert not early.onboard_control_sensors_health & PREARM_CHECK  # inside the boot window
    mc.wait("SYS_STATUS", pred=lambda m: m.onboard_control_sensors_health & PREARM_CHECK, timeout_s=10)
    assert mc.command(176, 1, 6, 0, n_acks=2) == [ACCEPTED, ACCEPTED]  # OFFBOARD, no signal yet
    t = time.monotonic()
    mc.wait("SYS_STATUS", pred=lambda m: not m.onboard_control_sensors_health & PREARM_CHECK, since=t)

    def body_setpoint():
        return pack_set_attitude_target(mc.mav, 0, 1, 1, 7 | 32, (2.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0,
                                        (0.0, 0.0, -0.72))

    stop = threading.Event()

    def stream():
        while not stop.is_set():
            with mc.send_lock:
                mc.send_raw(body_setpoint())
            time.sleep(0.05)

    streamer = threading.Thread(target=stream, daemon=True)
    streamer.start()
    try:
        t = time.monotonic()
        mc.wait("SYS_STATUS", pred=lambda m: m.onboard_control_sensors_health & PREARM_CHECK, since=t, timeout_s=5)
        assert mc.command(400, 1) == [ACCEPTED]
        # `thrust` is 0 in these frames: only a used thrust_body makes it climb.
        lp = mc.wait("LOCAL_POSITION_NED", pred=lambda m: m.z < -1.5, since=t, timeout_s=10)
        assert lp.vz < -0.5
        att = mc.of("ATTITUDE", since=t)[-1]
        assert abs(att.roll) < 0.1 and abs(att.pitch) < 0.1  # level: q normalised to identity
    finally:
        stop.set()
        streamer.join(2)


def test_position_streams_and_ground_truth_on_request_as_px4_sih(sim_factory):
    """What MAVSDK and QGroundControl read from PX4 SITL's onboard link: GPS_RAW_INT (SIH's 3D
    fix), GLOBAL_POSITION_INT (EKF2's global position), HOME_POSITION; HIL_STATE_QUATERNION (SIH's
    truth) only once asked for, with SIH's origin readable as parameters."""
    _proc, mc, _ = sim_factory()
    gps = mc.wait("GPS_RAW_INT")
    assert gps.fix_type == 3 and gps.satellites_visible == 10
    assert gps.lat == pytest.approx(47.397742e7, abs=2e2) and gps.lon == pytest.approx(8.545594e7, abs=3e2)
    assert gps.alt == pytest.approx(489400, abs=2500) and (gps.h_acc, gps.v_acc) == (900, 1780)
    gp = mc.wait("GLOBAL_POSITION_INT")
    assert gp.lat == pytest.approx(47.397742e7, abs=2e2) and abs(gp.relative_alt) < 1500
    home = mc.wait("HOME_POSITION", timeout_s=5)
    assert home.latitude == pytest.approx(47.397742e7, abs=2e2)
    time.sleep(0.3)
    assert not mc.of("HIL_STATE_QUATERNION")  # off on this link until requested
    assert mc.command(511, 115, 20000) == [ACCEPTED]  # MAV_CMD_SET_MESSAGE_INTERVAL, 50 Hz
    truth = mc.wait("HIL_STATE_QUATERNION")
    assert truth.time_usec == 0 and truth.attitude_quaternion[0] == pytest.approx(1.0, abs=1e-3)
    assert truth.lat == round(47.397742e7) and truth.alt == 489400 and truth.vz == 0
    mc.send(mc.mav.param_request_read_encode(1, 1, b"SIH_LOC_LAT0", -1))
    p = mc.wait("PARAM_VALUE", pred=lambda m: m.param_id == "SIH_LOC_LAT0")
    assert p.param_value == pytest.approx(47.397742, abs=1e-5)
