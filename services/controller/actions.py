"""What the sequencer asks its shell to do (the shell app.py or the closed loop in simflight.py
carries these out): send a setpoint, send a vehicle command request, publish the status."""

from __future__ import annotations

from dataclasses import dataclass

from schemas.messages import ControllerStatus, VehicleCommandRequest


@dataclass(frozen=True)
class SendSetpoint:
    q_wxyz: tuple[float, float, float, float]
    thrust: float
    sample_t_us: int = 0  # PX4 time of the IMU sample of the estimate it answers (0: idle stream)
    # the loop's trace of that estimate (AttitudeSetpoint's fields of the same names; 0: idle stream)
    sample_rx_us: int = 0
    sample_pub_us: int = 0
    estimate_pub_us: int = 0


@dataclass(frozen=True)
class SendPositionSetpoint:
    """PX4's own position controller flies (``setpoint_kind = "position"``): hold this NED point."""

    x_ned_m: float
    y_ned_m: float
    z_ned_m: float
    yaw_rad: float


@dataclass(frozen=True)
class SendCommand:
    token: int
    request: VehicleCommandRequest


@dataclass(frozen=True)
class PublishStatus:
    status: ControllerStatus


Action = SendSetpoint | SendPositionSetpoint | SendCommand | PublishStatus

SETPOINT_KINDS = ("attitude", "position")
