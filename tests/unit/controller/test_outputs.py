"""What the controller commands and the actions that send it (services/controller/outputs.py)."""

from __future__ import annotations

import math

import pytest

from schemas.frames import euler_to_quat
from services.controller.actions import SendPositionSetpoint, SendSetpoint
from services.controller.outputs import Outputs
from tests.unit.controller.sequencer_rig import estimate_at


def test_an_attitude_setpoint_at_the_held_heading_carries_the_trace_of_the_estimate_it_answers():
    out = Outputs(yaw_sp=0.5)
    assert math.isnan(out.z_sp) and math.isnan(out.thrust) and out.setpoints_sent == 0
    est = estimate_at(1_000_000)
    est.imu_rx_us, est.imu_pub_us, est.pub_us = 7, 9, 11
    actions: list = []
    out.attitude(actions, 0.1, -0.1, 0.45, est)
    out.attitude(actions, 0.0, 0.0, 0.05)  # idle: answers no estimate
    answer, idle = actions
    assert answer == SendSetpoint(euler_to_quat(0.1, -0.1, 0.5), 0.45, 1_000_000, 7, 9, 11)
    assert idle.sample_t_us == 0 and idle.q_wxyz == pytest.approx(euler_to_quat(0.0, 0.0, 0.5))
    assert out.setpoints_sent == 2


def test_a_position_setpoint_is_counted_with_the_others():
    out = Outputs(yaw_sp=-1.0)
    actions: list = []
    out.position(actions, 1.0, 2.0, -3.0)
    assert actions == [SendPositionSetpoint(1.0, 2.0, -3.0, -1.0)] and out.setpoints_sent == 1
