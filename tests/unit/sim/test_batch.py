"""Commander rules and outputs of the socket-free batch API (same core as the MAVLink shell)."""

from __future__ import annotations

import math

import pytest

from schemas.messages import (
    AttitudeSetpoint,
    BaroAltitude,
    CommandAck,
    GpsSample,
    GroundTruth,
    ImuSample,
    LocalPosition,
    Px4Attitude,
    StatusText,
    VehicleCommandRequest,
    VehicleStatus,
)
from services.px4 import mavlink as mav
from services.px4 import modes as pm
from services.sim.batch import BatchSim
from services.sim.params import SimParams

ACCEPTED, REJECTED = mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_TEMPORARILY_REJECTED


SET_MODE, ARM_DISARM = mav.MAV_CMD_DO_SET_MODE, mav.MAV_CMD_COMPONENT_ARM_DISARM


ARM_DENIED = "Arming denied: Resolve system health failures first"


def texts(msgs):
    return [m.text for m in msgs if isinstance(m, StatusText)]


def ready_sim(**kw) -> BatchSim:
    sim = BatchSim(seed=1, boot_arming_delay_s=0.2, **kw)
    sim.run_for(0.3)
    return sim


def offboard_armed(sim: BatchSim, thrust: float = 0.7) -> None:
    sim.set_attitude_target((1, 0, 0, 0), thrust=thrust)
    assert sim.command("set_mode", mode="OFFBOARD")[0] == ACCEPTED
    assert sim.command("arm") == (ACCEPTED, ["Armed by external command"])


def test_output_rates_and_clock():
    sim = BatchSim(seed=0)
    msgs = sim.run_for(1.0)
    count = {}
    for m in msgs:
        count[type(m)] = count.get(type(m), 0) + 1
    assert count[ImuSample] == 250
    assert count[LocalPosition] == count[Px4Attitude] == 50
    assert count[BaroAltitude] == 10  # as PX4 streams SIH's baro
    assert count[GpsSample] == 8  # SIH's GPS
    assert count[GroundTruth] == 100
    assert 5 <= count[VehicleStatus] <= 7
    assert sim.time_us == 1_000_000
    imu = [m for m in msgs if isinstance(m, ImuSample)]
    assert [m.t_us for m in imu[:3]] == [4000, 8000, 12000]
    assert [m.seq for m in imu[:3]] == [1, 2, 3]
    # baro rides on every 25th IMU sample (10 Hz), as HIGHRES_IMU's fields_updated does
    with_baro = [m for m in imu if m.pressure_alt_m == m.pressure_alt_m]
    assert len(with_baro) == 10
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
    assert sim.command("arm") == (REJECTED, ["Preflight Fail: heading estimate not stable"])
    assert not sim.armed
    sim.run_for(1.0)
    assert sim.command("arm") == (ACCEPTED, ["Armed by external command"])  # Hold on the ground
    assert sim.armed


def test_offboard_rules():
    sim = ready_sim()
    # 1. disarmed: OFFBOARD always accepted, signal or not
    assert sim.command("set_mode", mode="OFFBOARD") == (ACCEPTED, [])
    assert sim.nav_state_name == "OFFBOARD"
    # 2. arming in OFFBOARD without the signal
    assert sim.command("arm") == (REJECTED, ["Arming denied: Resolve system health failures first"])
    # 3. arming in Hold on the ground
    assert sim.command("set_mode", mode="HOLD")[0] == ACCEPTED
    assert sim.command("arm")[0] == ACCEPTED
    # 4. armed, OFFBOARD without the signal: mode stays
    res, txt = sim.command("set_mode", mode="OFFBOARD")
    assert res == REJECTED and txt == ["Switching to Offboard is currently not available"]
    assert sim.nav_state_name == "AUTO_LOITER"
    # with a signal it is accepted; a stale one (older than COM_OF_LOSS_T) is not
    sim.set_attitude_target((1, 0, 0, 0), thrust=0.0)
    sim.run_for(1.2)
    assert sim.command("set_mode", mode="OFFBOARD")[0] == REJECTED
    sim.set_position_target(0, 0, -2)
    assert sim.command("set_mode", mode="OFFBOARD") == (ACCEPTED, [])


def test_do_set_mode_gives_two_acks():
    sim = ready_sim()
    core_ap = sim.autopilot
    assert core_ap.command(sim.time_us, SET_MODE, 1, 6, 0) == [ACCEPTED, ACCEPTED]
    core_ap.command(sim.time_us, SET_MODE, 1, 4, 3)
    core_ap.command(sim.time_us, ARM_DISARM, 1)
    assert core_ap.command(sim.time_us, SET_MODE, 1, 6, 0) == [ACCEPTED, REJECTED]
    # and the batch API publishes both as CommandAck
    sim.command("set_mode", mode="OFFBOARD")
    acks = [m for m in sim.step(1) if isinstance(m, CommandAck)]
    assert [a.result for a in acks] == [ACCEPTED, REJECTED] and acks[0].command == 176


def test_any_mode_selectable_disarmed_then_arming_refused_as_px4():
    """UserModeIntention: disarmed, every mode is accepted; the mode requirements refuse at arming
    (no RC for the manual modes, no mission) with the commander's generic reason."""
    sim = ready_sim()
    for mode, nav in (("POSCTL", "POSCTL"), ("MANUAL", "MANUAL"), ("ALTCTL", "ALTCTL"), ("STABILIZED", "STAB"),
                      ("ACRO", "ACRO"), ("POSITION_SLOW", "POSITION_SLOW"), ("ALTITUDE_CRUISE", "ALTITUDE_CRUISE"),
                      ("MISSION", "AUTO_MISSION"), ("RETURN", "AUTO_RTL"), ("LAND", "AUTO_LAND")):
        assert sim.command("set_mode", mode=mode) == (ACCEPTED, []), mode
        assert sim.nav_state_name == nav
        assert not sim.autopilot.prearm_ok(sim.time_us)
        assert sim.command("arm") == (REJECTED, [ARM_DENIED]), mode
        assert sim.command("arm", force=True)[0] == REJECTED  # external: the checks run even when forced
        assert not sim.armed
    assert sim.command("set_mode", mode="HOLD")[0] == ACCEPTED
    assert sim.autopilot.prearm_ok(sim.time_us)


def test_armed_modes_that_cannot_run_are_refused_with_a_rate_limited_text():
    sim = ready_sim()
    assert sim.command("arm")[0] == ACCEPTED  # Hold
    assert sim.command("set_mode", mode="POSCTL") == (REJECTED, ["Switching to Position is currently not available"])
    assert sim.nav_state_name == "AUTO_LOITER"
    # PX4 prints the refusal at most once a second
    assert sim.command("set_mode", mode="MISSION") == (REJECTED, [])
    sim.run_for(1.1)
    assert sim.command("set_mode", mode="MISSION") == (REJECTED, ["Switching to Mission is currently not available"])
    # ... and only for a ground station's command (source component 190)
    sim.run_for(1.1)
    ap = sim.autopilot
    n = len(ap.texts)
    assert ap.command(sim.time_us, SET_MODE, 1, 3, 0, source_component=191) == [ACCEPTED, REJECTED]
    assert len(ap.texts) == n
    assert sim.nav_state_name == "AUTO_LOITER" and sim.armed


def test_do_set_mode_decoded_like_px4s_commander():
    sim = ready_sim()
    ap = sim.autopilot

    def set_mode(*p):
        n = len(ap.texts)
        return ap.command(sim.time_us, SET_MODE, *p), [t for _t, _s, t in ap.texts[n:]]

    assert set_mode(1, 3, 1) == ([ACCEPTED, ACCEPTED], []) and sim.nav_state_name == "POSCTL"  # ORBIT: DO_ORBIT only
    assert set_mode(1, 4, 0)[0] == [ACCEPTED, ACCEPTED] and sim.nav_state_name == "AUTO_MISSION"
    assert set_mode(1, 4, 1) == ([ACCEPTED, REJECTED], ["Unsupported auto mode"])  # AUTO.READY
    assert sim.nav_state_name == "AUTO_MISSION"
    assert set_mode(1, 10, 0) == ([ACCEPTED, ACCEPTED], [])  # TERMINATION: acked, not handled
    assert sim.nav_state_name == "AUTO_MISSION"
    assert set_mode(0x40 | 0x10, 0, 0)[0] == [ACCEPTED, ACCEPTED] and sim.nav_state_name == "STAB"  # base mode only
    assert set_mode(1, 4, 3)[0] == [ACCEPTED, ACCEPTED] and sim.nav_state_name == "AUTO_LOITER"


def test_heartbeat_modes_come_from_the_shared_px4_tables():
    """custom_mode of every nav_state decodes back with services.px4.modes (what the bridge reads)."""
    from services.sim.commander import base_mode_of, custom_mode_of

    for nav, name in pm.NAV_STATE_NAMES.items():
        got, _name, _main, _sub = pm.nav_state_from_heartbeat(base_mode_of(nav, False), custom_mode_of(nav))
        assert got == (pm.NAV_AUTO_LAND if nav == pm.NAV_DESCEND else nav), name
    assert custom_mode_of(pm.NAV_TERMINATION) == pm.pack_custom_mode(pm.MAIN_TERMINATION) == 0x000A0000
    assert base_mode_of(pm.NAV_POSCTL, False) == 0x51 and base_mode_of(pm.NAV_ACRO, True) == 0xC1
    assert base_mode_of(pm.NAV_OFFBOARD, True) == 0x91 and base_mode_of(pm.NAV_OFFBOARD, True, False) == 0x81


def test_termination_failsafe_reports_main_mode_10_and_stays():
    sim = ready_sim(params=SimParams(px4={"COM_OBL_RC_ACT": 6, "COM_OF_LOSS_T": 0.5}))
    offboard_armed(sim)
    for _ in range(20):
        sim.set_attitude_target((1, 0, 0, 0), thrust=0.7)
        sim.step(50)
    assert sim.run_until(lambda s: s.failsafe, timeout_s=1.0)
    ap = sim.autopilot
    assert sim.nav_state_name == "TERMINATION"
    assert ap.custom_mode == 0x000A0000 and ap.base_mode == 0x81
    assert ap.system_status == mav.MAV_STATE_FLIGHT_TERMINATION
    assert pm.nav_state_from_heartbeat(ap.base_mode, ap.custom_mode)[1] == "TERMINATION"
    sim.step(100)
    assert max(sim.plant.u) == 0.0  # outputs off
    assert sim.command("set_mode", mode="HOLD")[0] == REJECTED  # never out of Termination
    assert sim.nav_state_name == "TERMINATION"


def test_stream_mode_arm_climbs_and_takeoff_detected():
    sim = ready_sim()
    msgs = []
    for _ in range(20):  # ~1 s at 20 Hz
        sim.set_attitude_target((1, 0, 0, 0), thrust=0.75)
        msgs += sim.step(50)
    assert sim.command("set_mode", mode="OFFBOARD") == (ACCEPTED, [])
    assert sim.command("arm") == (ACCEPTED, ["Armed by external command"])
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
    last = sim.autopilot.offboard.last_signal_us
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
    assert sim.command("land") == (ACCEPTED, ["Landing at current position"])
    assert sim.nav_state_name == "AUTO_LAND"
    msgs = []
    assert sim.run_until(lambda s: not s.armed, timeout_s=15.0, sink=msgs)
    assert texts(msgs)[-2:] == ["Landing detected", "Disarmed by landing"]
    # UserModeIntention::onDisarm: back to the last selected mode that does not prevent arming
    assert sim.nav_state_name == "OFFBOARD"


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
    assert sim.command("disarm") == (REJECTED, ["Disarming denied: not landed"])
    assert sim.command("disarm", force=True)[0] == ACCEPTED and not sim.armed


def test_mav_fwdextsp_zero_ignores_setpoints():
    sim = ready_sim()
    assert sim.command("set_param", param_name="MAV_FWDEXTSP", param_value=0)[0] == ACCEPTED
    assert not sim.set_attitude_target((1, 0, 0, 0), thrust=0.5)
    sim.command("set_mode", mode="HOLD")
    sim.command("arm")
    assert sim.command("set_mode", mode="OFFBOARD")[0] == REJECTED


def test_any_attitude_target_refreshes_the_signal_and_q_is_normalised():
    """mavlink_receiver.cpp publishes offboard_control_mode for every SET_ATTITUDE_TARGET with the
    attitude (or roll and pitch rates) used, whatever the values; AttitudeControl normalises q."""
    sim = ready_sim()
    ap = sim.autopilot
    assert sim.set_attitude_target((2.0, 0.0, 0.0, 0.0), thrust=0.5)  # |q| = 2: taken, normalised
    assert ap.offboard.setpoint.q == (1.0, 0.0, 0.0, 0.0) and ap.offboard.last_signal_us == sim.time_us
    assert sim.set_attitude_target((0.0, 0.0, 0.0, 0.3), thrust=0.5)
    assert ap.offboard.setpoint.q == pytest.approx((0.0, 0.0, 0.0, 1.0))
    sim.run_for(0.5)
    for bad in ({"q_wxyz": (float("nan"), 0, 0, 0), "thrust": 0.5}, {"q_wxyz": (0, 0, 0, 0), "thrust": 0.5},
                {"q_wxyz": (1, 0, 0, 0), "thrust": float("inf")},
                {"q_wxyz": (1, 0, 0, 0), "thrust_body": (0.0, 0.0, float("nan"))}):
        sim.step(10)
        assert not sim.set_attitude_target(**bad)  # not used: the previous setpoint stays ...
        assert ap.offboard.last_signal_us == sim.time_us  # ... but the signal is refreshed, as PX4 does
    assert ap.offboard.setpoint.q == pytest.approx((0.0, 0.0, 0.0, 1.0))
    assert ap.counters["setpoints_invalid"] == 4
    # the refreshed signal lets an armed vehicle switch to OFFBOARD, even from an odd quaternion
    assert sim.command("arm")[0] == ACCEPTED
    sim.run_for(1.2)
    assert sim.command("set_mode", mode="OFFBOARD")[0] == REJECTED  # signal lost
    assert sim.set_attitude_target((0.5, 0.0, 0.0, 0.0), thrust=0.1)
    assert sim.command("set_mode", mode="OFFBOARD")[0] == ACCEPTED


def test_attitude_target_fields_as_mavlink_receiver_reads_them():
    sim = ready_sim()
    ap = sim.autopilot
    t = sim.time_us
    # attitude + rates: only the yaw rate is used (feed-forward), thrust from `thrust`
    assert ap.set_attitude_target(t, 0, (1, 0, 0, 0), (0.5, 0.6, 0.7), 0.4)
    assert ap.offboard.setpoint.kind == "attitude" and ap.offboard.setpoint.yaw_ff == pytest.approx(0.7)
    assert ap.offboard.setpoint.thrust == pytest.approx(0.4)
    # THROTTLE_IGNORE: PX4 leaves thrust_body at zero
    assert ap.set_attitude_target(t, mav.ATT_IGNORE_THROTTLE | 7, (1, 0, 0, 0), (0, 0, 0), 0.4)
    assert ap.offboard.setpoint.thrust == 0.0 and math.isnan(ap.offboard.setpoint.yaw_ff)
    # attitude ignored, roll and pitch rates used: a body-rate setpoint
    mask = mav.ATT_IGNORE_ATTITUDE | mav.ATT_IGNORE_YAW_RATE
    assert ap.set_attitude_target(t, mask, (0, 0, 0, 0), (0.1, 0.2, 9), 0.3)
    assert ap.offboard.setpoint.kind == "rates" and ap.offboard.setpoint.rates == (0.1, 0.2, 0.0)
    assert ap.offboard.offboard_attitude is False
    # attitude ignored and the roll rate ignored: nothing for PX4 to publish, no signal
    ap.offboard.last_signal_us = None
    mask = mav.ATT_IGNORE_ATTITUDE | mav.ATT_IGNORE_ROLL_RATE
    assert not ap.set_attitude_target(t, mask, (1, 0, 0, 0), (0, 0, 0), 0.3)
    assert ap.offboard.last_signal_us is None and ap.counters["setpoints_no_control_flag"] == 1


def test_body_rate_setpoint_flies_rates_with_stabilize_bit_clear():
    sim = ready_sim()
    ap = sim.autopilot
    mask = mav.ATT_IGNORE_ATTITUDE
    assert ap.set_attitude_target(sim.time_us, mask, (0, 0, 0, 0), (0.0, 0.0, 0.0), 0.6)
    assert sim.command("set_mode", mode="OFFBOARD")[0] == ACCEPTED
    assert sim.command("arm")[0] == ACCEPTED
    for _ in range(30):
        ap.set_attitude_target(sim.time_us, mask, (0, 0, 0, 0), (0.0, 0.0, 0.0), 0.6)
        sim.step(20)
    for _ in range(100):  # 2 s of yaw rate 1 rad/s
        ap.set_attitude_target(sim.time_us, mask, (0, 0, 0, 0), (0.0, 0.0, 1.0), 0.6)
        sim.step(20)
    assert sim.truth.angular_velocity_frd_rad_s[2] == pytest.approx(1.0, abs=0.2)
    assert abs(sim.truth.roll_rad) < 0.1 and abs(sim.truth.pitch_rad) < 0.1
    assert ap.base_mode == 0x81  # OFFBOARD with body rates: no attitude control, no STABILIZE bit


def test_position_target_fields_as_mavlink_receiver_reads_them():
    sim = ready_sim()
    ap = sim.autopilot
    t = sim.time_us
    only_pos = mav.POS_TYPE_MASK_POSITION_YAW
    msgs = []

    def new_texts():
        out = [m.text for m in sim.step(1) if isinstance(m, StatusText)]
        msgs.extend(out)
        return out

    assert not ap.set_position_target(t, 7, only_pos, (0, 0, -1))
    assert new_texts() == ["SET_POSITION_TARGET_LOCAL_NED coordinate frame 7 unsupported"]
    assert not ap.set_position_target(t, mav.MAV_FRAME_BODY_NED, only_pos, (0, 0, -1))  # BODY_NED: no positions
    assert new_texts() == ["SET_POSITION_TARGET_LOCAL_NED invalid"]
    assert ap.offboard.last_signal_us is None
    # FORCE_SET is refused only together with an acceleration
    assert not ap.set_position_target(t, mav.MAV_FRAME_LOCAL_NED, 0b000111000 | mav.POS_FORCE_SET, (0, 0, -1))
    assert new_texts() == ["SET_POSITION_TARGET_LOCAL_NED force not supported"]
    assert ap.set_position_target(t, mav.MAV_FRAME_LOCAL_NED, only_pos | mav.POS_FORCE_SET, (0, 0, -1))
    assert ap.offboard.last_signal_us == t
    # an infinite field: the signal is refreshed, the setpoint is not used
    sim.step(10)
    t = sim.time_us
    assert not ap.set_position_target(t, mav.MAV_FRAME_LOCAL_NED, only_pos, (0, float("inf"), -1))
    assert ap.offboard.last_signal_us == t and ap.offboard.setpoint.pos == (0.0, 0.0, -1.0)
    # BODY_NED velocity is rotated by the attitude: nose east, forward is +y
    sim.plant.reset(yaw_rad=math.pi / 2)
    assert ap.set_position_target(t, mav.MAV_FRAME_BODY_NED, 0b111000111 | 0x400 | 0x800, (0, 0, 0), (1.0, 0, 0))
    sp = ap.offboard.setpoint
    assert sp.vel == pytest.approx((0.0, 1.0, 0.0), abs=1e-9) and math.isnan(sp.pos[0])


def test_acceleration_only_setpoint_accelerates():
    sim = ready_sim(noise=0.0)  # the control law on a perfect estimate
    sim.set_position_target(0.0, 0.0, -3.0)
    offboard_armed(sim)
    for _ in range(150):
        sim.set_position_target(0.0, 0.0, -3.0)
        sim.step(20)
    ap = sim.autopilot
    acc_only = 0b000111111 | mav.POS_IGNORE_YAW | mav.POS_IGNORE_YAW_RATE
    for _ in range(100):  # 2 s of 0.5 m/s^2 north (linear drag 1/s: v -> 0.5 (1 - e^-t))
        ap.set_position_target(sim.time_us, mav.MAV_FRAME_LOCAL_NED, acc_only, (0, 0, 0), (0, 0, 0), 0, 0,
                               (0.5, 0.0, 0.0))
        sim.step(20)
    t = sim.truth
    assert 0.3 < t.velocity_ned_m_s[0] < 0.6
    assert abs(t.velocity_ned_m_s[1]) < 0.15 and abs(t.position_ned_m[2] + 3.0) < 1.0


def test_position_setpoint_flies_there():
    sim = ready_sim(noise=0.0)  # the control law on a perfect estimate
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
    assert r.ok and r.acks == [ACCEPTED, ACCEPTED]
    r = sim.handle(VehicleCommandRequest(command="arm"))
    assert r.ok and r.status_texts == ["Armed by external command"]
    r = sim.handle(VehicleCommandRequest(command="get_param", param_name="COM_OF_LOSS_T"))
    assert r.ok and r.param_value == 1.0
    r = sim.handle(VehicleCommandRequest(command="set_mode", mode="NOPE"))
    assert not r.ok and "unknown mode" in r.message
    assert not sim.handle(AttitudeSetpoint(q_wxyz=(1.0, 0.0, 0.0, 0.0), thrust_body=(0.0, 0.0, float("nan"))))
