"""Commander rules and outputs of the socket-free batch API (same core as the MAVLink shell)."""

from __future__ import annotations

import pytest

from schemas.messages import (
    AttitudeSetpoint,
    BaroAltitude,
    CommandAck,
    GroundTruth,
    ImuSample,
    LocalPosition,
    Px4Attitude,
    StatusText,
    VehicleCommandRequest,
    VehicleStatus,
)
from services.sim import autopilot as ap
from services.sim.batch import BatchSim
from services.sim.params import SimParams


def texts(msgs):
    return [m.text for m in msgs if isinstance(m, StatusText)]


def ready_sim(**kw) -> BatchSim:
    sim = BatchSim(seed=1, boot_arming_delay_s=0.2, **kw)
    sim.run_for(0.3)
    return sim


def offboard_armed(sim: BatchSim, thrust: float = 0.7) -> None:
    sim.set_attitude_target((1, 0, 0, 0), thrust=thrust)
    assert sim.command("set_mode", mode="OFFBOARD")[0] == ap.ACCEPTED
    assert sim.command("arm") == (ap.ACCEPTED, ["Armed by external command"])


def test_output_rates_and_clock():
    sim = BatchSim(seed=0)
    msgs = sim.run_for(1.0)
    count = {}
    for m in msgs:
        count[type(m)] = count.get(type(m), 0) + 1
    assert count[ImuSample] == 250
    assert count[LocalPosition] == count[BaroAltitude] == count[Px4Attitude] == 50
    assert count[GroundTruth] == 100
    assert 5 <= count[VehicleStatus] <= 7
    assert sim.time_us == 1_000_000
    imu = [m for m in msgs if isinstance(m, ImuSample)]
    assert [m.t_us for m in imu[:3]] == [4000, 8000, 12000]
    assert [m.seq for m in imu[:3]] == [1, 2, 3]
    # baro rides on every 5th IMU sample (50 Hz), as HIGHRES_IMU's fields_updated does
    with_baro = [m for m in imu if m.pressure_alt_m == m.pressure_alt_m]
    assert len(with_baro) == 50
    truth = [m for m in msgs if isinstance(m, GroundTruth)]
    assert truth[-1].t_us == 1_000_000 and truth[-1].on_ground
    baro = [m for m in msgs if isinstance(m, BaroAltitude)]
    assert baro[0].z_ned_m == 0.0 and abs(baro[-1].z_ned_m) < 1.0
    ordered = [m.t_us for m in msgs]
    assert ordered == sorted(ordered)
    st = [m for m in msgs if isinstance(m, VehicleStatus)][-1]
    assert st.nav_state == 4 and st.nav_state_name == "AUTO_LOITER" and not st.armed
    assert st.custom_mode == 0x03040000 and st.base_mode == 0x1D and st.landed_state_name == "ON_GROUND"


def test_imu_rate_option():
    sim = BatchSim(imu_hz=1000.0)
    assert sum(isinstance(m, ImuSample) for m in sim.run_for(0.1)) == 100


def test_boot_in_hold_and_arming_refused_during_boot_window():
    sim = BatchSim(seed=1)  # default 5 s "heading estimate not stable"
    assert sim.nav_state_name == "AUTO_LOITER"
    sim.run_for(4.5)
    assert sim.command("arm") == (ap.TEMPORARILY_REJECTED, ["Preflight Fail: heading estimate not stable"])
    assert not sim.armed
    sim.run_for(1.0)
    assert sim.command("arm") == (ap.ACCEPTED, ["Armed by external command"])  # Hold on the ground
    assert sim.armed


def test_offboard_rules():
    sim = ready_sim()
    # 1. disarmed: OFFBOARD always accepted, signal or not
    assert sim.command("set_mode", mode="OFFBOARD") == (ap.ACCEPTED, [])
    assert sim.nav_state_name == "OFFBOARD"
    # 2. arming in OFFBOARD without the signal
    assert sim.command("arm") == (ap.TEMPORARILY_REJECTED, ["Arming denied: Resolve system health failures first"])
    # 3. arming in Hold on the ground
    assert sim.command("set_mode", mode="HOLD")[0] == ap.ACCEPTED
    assert sim.command("arm")[0] == ap.ACCEPTED
    # 4. armed, OFFBOARD without the signal: mode stays
    res, txt = sim.command("set_mode", mode="OFFBOARD")
    assert res == ap.TEMPORARILY_REJECTED and txt == ["Switching to Offboard is currently not available"]
    assert sim.nav_state_name == "AUTO_LOITER"
    # with a signal it is accepted; a stale one (older than COM_OF_LOSS_T) is not
    sim.set_attitude_target((1, 0, 0, 0), thrust=0.0)
    sim.run_for(1.2)
    assert sim.command("set_mode", mode="OFFBOARD")[0] == ap.TEMPORARILY_REJECTED
    sim.set_position_target(0, 0, -2)
    assert sim.command("set_mode", mode="OFFBOARD") == (ap.ACCEPTED, [])


def test_do_set_mode_gives_two_acks():
    sim = ready_sim()
    core_ap = sim.autopilot
    assert core_ap.command(sim.time_us, ap.CMD_DO_SET_MODE, 1, 6, 0) == [ap.ACCEPTED, ap.ACCEPTED]
    core_ap.command(sim.time_us, ap.CMD_DO_SET_MODE, 1, 4, 3)
    core_ap.command(sim.time_us, ap.CMD_COMPONENT_ARM_DISARM, 1)
    assert core_ap.command(sim.time_us, ap.CMD_DO_SET_MODE, 1, 6, 0) == [ap.ACCEPTED, ap.TEMPORARILY_REJECTED]
    # and the batch API publishes both as CommandAck
    sim.command("set_mode", mode="OFFBOARD")
    acks = [m for m in sim.step(1) if isinstance(m, CommandAck)]
    assert [a.result for a in acks] == [ap.ACCEPTED, ap.TEMPORARILY_REJECTED] and acks[0].command == 176


def test_modes_needing_rc_are_refused():
    sim = ready_sim()
    res, txt = sim.command("set_mode", mode="POSCTL")
    assert res == ap.TEMPORARILY_REJECTED and txt == ["Switching to Position is currently not available"]
    with pytest.raises(ValueError):
        sim.command("set_mode", mode="WARP")


def test_stream_mode_arm_climbs_and_takeoff_detected():
    sim = ready_sim()
    msgs = []
    for _ in range(20):  # ~1 s at 20 Hz
        sim.set_attitude_target((1, 0, 0, 0), thrust=0.75)
        msgs += sim.step(50)
    assert sim.command("set_mode", mode="OFFBOARD") == (ap.ACCEPTED, [])
    assert sim.command("arm") == (ap.ACCEPTED, ["Armed by external command"])
    for _ in range(40):
        sim.set_attitude_target((1, 0, 0, 0), thrust=0.75)
        msgs += sim.step(50)
    assert "Takeoff detected" in texts(msgs)
    assert sim.truth.position_ned_m[2] < -3.0
    st = [m for m in msgs if isinstance(m, VehicleStatus)][-1]
    assert st.armed and st.base_mode == 0x91 and st.custom_mode == 0x00060000 and st.landed_state_name == "IN_AIR"


def test_setpoints_used_only_in_offboard():
    sim = ready_sim()
    sim.command("arm")  # Hold, on the ground
    for _ in range(50):
        sim.set_attitude_target((1, 0, 0, 0), thrust=0.9)
        sim.step(20)
    assert sim.truth.on_ground and sim.nav_state_name == "AUTO_LOITER"


def test_offboard_loss_failsafe_return_land_and_disarm():
    sim = ready_sim()
    offboard_armed(sim)
    for _ in range(30):
        sim.set_position_target(0, 0, -3)
        sim.step(50)
    last = sim.autopilot.last_signal_us
    msgs = []
    sim.run_until(lambda s: s.failsafe, timeout_s=2.0, sink=msgs)
    fs = [m for m in msgs if isinstance(m, StatusText) and m.text == "Failsafe activated"]
    assert fs and 1.0e6 <= fs[0].t_us - last <= 1.1e6  # COM_OF_LOSS_T = 1 s
    assert sim.nav_state_name == "AUTO_RTL"  # COM_OBL_RC_ACT 0 needs RC -> NAV_RCL_ACT 2 (Return)
    st = [m for m in msgs if isinstance(m, VehicleStatus)]
    assert st and st[-1].failsafe and st[-1].custom_mode == 0x05040000
    assert sim.run_until(lambda s: not s.armed, timeout_s=20.0, sink=msgs)
    t = texts(msgs)
    assert t.index("Landing detected") < t.index("Disarmed by landing")
    assert sim.truth.on_ground


def test_offboard_loss_action_land_param():
    sim = ready_sim(params=SimParams(px4={"COM_OBL_RC_ACT": 4, "COM_OF_LOSS_T": 0.5}))
    offboard_armed(sim)
    for _ in range(20):
        sim.set_attitude_target((1, 0, 0, 0), thrust=0.7)
        sim.step(50)
    sim.run_until(lambda s: s.failsafe, timeout_s=1.0)
    assert sim.nav_state_name == "AUTO_LAND"


def test_land_command_lands_and_auto_disarms():
    sim = ready_sim()
    offboard_armed(sim)
    for _ in range(40):
        sim.set_position_target(0, 0, -2)
        sim.step(50)
    assert sim.command("land") == (ap.ACCEPTED, [])
    assert sim.nav_state_name == "AUTO_LAND"
    msgs = []
    assert sim.run_until(lambda s: not s.armed, timeout_s=15.0, sink=msgs)
    assert texts(msgs)[-2:] == ["Landing detected", "Disarmed by landing"]


def test_preflight_auto_disarm_when_never_taking_off():
    sim = ready_sim(params=SimParams(px4={"COM_DISARM_PRFLT": 2.0}))
    sim.command("arm")
    msgs = sim.run_for(1.9)
    assert sim.armed
    msgs += sim.run_for(0.3)
    assert not sim.armed and "Disarmed by auto preflight disarming" in texts(msgs)


def test_disarm_in_air_denied_unless_forced():
    sim = ready_sim()
    offboard_armed(sim)
    for _ in range(30):
        sim.set_position_target(0, 0, -3)
        sim.step(50)
    assert sim.command("disarm") == (ap.TEMPORARILY_REJECTED, ["Disarming denied: not landed"])
    assert sim.command("disarm", force=True)[0] == ap.ACCEPTED and not sim.armed


def test_mav_fwdextsp_zero_ignores_setpoints():
    sim = ready_sim()
    assert sim.command("set_param", param_name="MAV_FWDEXTSP", param_value=0)[0] == ap.ACCEPTED
    assert not sim.set_attitude_target((1, 0, 0, 0), thrust=0.5)
    sim.command("set_mode", mode="HOLD")
    sim.command("arm")
    assert sim.command("set_mode", mode="OFFBOARD")[0] == ap.TEMPORARILY_REJECTED


def test_invalid_setpoints_are_refused():
    sim = ready_sim()
    assert not sim.set_attitude_target((float("nan"), 0, 0, 0), thrust=0.5)
    assert not sim.set_attitude_target((0, 0, 0, 0), thrust=0.5)
    assert not sim.set_attitude_target((1, 0, 0, 0), thrust=float("inf"))
    assert not sim.autopilot.set_position_target(sim.time_us, 7, 0, (0, 0, 0))  # frame not LOCAL/BODY NED
    assert not sim.autopilot.set_position_target(sim.time_us, 1, 512, (0, 0, 0))  # FORCE_SET
    assert sim.autopilot.last_signal_us is None


def test_position_setpoint_flies_there():
    sim = ready_sim()
    sim.set_position_target(1.0, -1.0, -4.0, yaw_rad=0.5)
    offboard_armed(sim)
    for _ in range(160):
        sim.set_position_target(1.0, -1.0, -4.0, yaw_rad=0.5)
        sim.step(50)
    t = sim.truth
    assert t.position_ned_m == pytest.approx((1.0, -1.0, -4.0), abs=0.15)
    assert t.yaw_rad == pytest.approx(0.5, abs=0.05)


def test_handle_stack_messages_like_the_bridge():
    sim = ready_sim()
    assert sim.handle(AttitudeSetpoint(q_wxyz=(1.0, 0.0, 0.0, 0.0), thrust=0.7))
    r = sim.handle(VehicleCommandRequest(command="set_mode", mode="OFFBOARD"))
    assert r.ok and r.acks == [ap.ACCEPTED, ap.ACCEPTED]
    r = sim.handle(VehicleCommandRequest(command="arm"))
    assert r.ok and r.status_texts == ["Armed by external command"]
    r = sim.handle(VehicleCommandRequest(command="get_param", param_name="COM_OF_LOSS_T"))
    assert r.ok and r.param_value == 1.0
    r = sim.handle(VehicleCommandRequest(command="set_mode", mode="NOPE"))
    assert not r.ok and "unknown mode" in r.message
    assert not sim.handle(AttitudeSetpoint(q_wxyz=(1.0, 0.0, 0.0, 0.0), thrust_body=(0.0, 0.0, float("nan"))))
