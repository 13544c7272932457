"""What the controller commands now, and the actions that send it (pure: no I/O).

The last setpoint's values stay readable (the status publishes them, the batch flight logs
them): the height and vertical speed asked for (NaN when none: idle, PX4 landing), the thrust,
roll and pitch, and the heading held. Every setpoint sent, of either kind, is counted (the setpoint
watch compares the count with what the bridge forwarded).
"""

from __future__ import annotations

import math

from schemas.frames import euler_to_quat
from schemas.messages import EstimatorState
from services.controller.actions import Action, SendPositionSetpoint, SendSetpoint


class Outputs:
    def __init__(self, yaw_sp: float) -> None:
        self.z_sp = math.nan  # NED, m
        self.vz_sp = math.nan  # NED, m/s
        self.thrust = math.nan  # 0..1
        self.roll_sp = 0.0  # rad
        self.pitch_sp = 0.0
        self.yaw_sp = yaw_sp  # the heading held (rad)
        self.setpoints_sent = 0

    def attitude(self, actions: list[Action], roll_rad: float, pitch_rad: float, thrust: float,
                 answers: EstimatorState | None = None) -> None:
        """An attitude setpoint at the held heading; ``answers``: the estimate it answers (its
        IMU time and the loop's trace go with it), None for an idle one."""
        self.setpoints_sent += 1
        q = euler_to_quat(roll_rad, pitch_rad, self.yaw_sp)
        if answers is None:
            actions.append(SendSetpoint(q, thrust))
        else:
            actions.append(SendSetpoint(q, thrust, answers.t_us, answers.imu_rx_us, answers.imu_pub_us,
                                        answers.pub_us))

    def position(self, actions: list[Action], x_ned_m: float, y_ned_m: float, z_ned_m: float) -> None:
        """A position setpoint for PX4's own position controller, at the held heading."""
        self.setpoints_sent += 1
        actions.append(SendPositionSetpoint(x_ned_m, y_ned_m, z_ned_m, self.yaw_sp))
