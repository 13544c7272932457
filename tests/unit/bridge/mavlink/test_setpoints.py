"""Checked setpoints as SET_ATTITUDE_TARGET / SET_POSITION_TARGET_LOCAL_NED fields
(mavlink/setpoints.py): type masks and values. Pure."""

from __future__ import annotations

import pytest

from services.px4_bridge.gate import SetpointGate
from services.px4_bridge.mavlink.setpoints import attitude_target_fields, position_target_fields
from tests.support.builders import NOW_US as NOW
from tests.support.builders import attitude_setpoint as att
from tests.support.builders import position_setpoint as pos


def test_attitude_type_mask_thrust():
    g = SetpointGate()
    f = attitude_target_fields(g.check_attitude(att(thrust=0.6), NOW).command)
    assert f["type_mask"] == 1 | 2 | 4  # body rates ignored, thrust used
    assert f["thrust"] == 0.6 and f["thrust_body"] == (0.0, 0.0, 0.0)


def test_attitude_type_mask_thrust_body_sets_bit_32():
    g = SetpointGate()
    f = attitude_target_fields(g.check_attitude(att(thrust=None, thrust_body=(0.0, 0.1, -0.55)), NOW).command)
    assert f["type_mask"] == 1 | 2 | 4 | 32
    assert f["thrust_body"] == (0.0, 0.1, -0.55)
    assert f["thrust"] == pytest.approx(0.55)


def test_attitude_type_mask_with_body_rates_keeps_rates():
    g = SetpointGate()
    f = attitude_target_fields(g.check_attitude(att(body_rates_frd_rad_s=(0.1, -0.2, 0.3)), NOW).command)
    assert f["type_mask"] == 0
    assert f["body_rates"] == (0.1, -0.2, 0.3)


def test_position_type_mask_2552_for_position_and_yaw():
    g = SetpointGate()
    f = position_target_fields(g.check_position(pos(yaw_rad=0.3), NOW).command)
    assert f["type_mask"] == 2552
    assert f["frame"] == 1  # MAV_FRAME_LOCAL_NED
    assert f["position"] == (0.0, 0.0, -5.0) and f["yaw"] == 0.3


def test_position_type_mask_uses_the_velocities_given():
    g = SetpointGate()
    f = position_target_fields(g.check_position(pos(vz_ned_m_s=-1.0), NOW).command)
    assert f["type_mask"] == 2552 & ~32
    assert f["velocity"] == (0.0, 0.0, -1.0)
    f = position_target_fields(g.check_position(pos(t_us=NOW - 100, vx_ned_m_s=1.0, vy_ned_m_s=2.0,
                                                    vz_ned_m_s=3.0), NOW).command)
    assert f["type_mask"] == 2552 & ~(8 | 16 | 32)
