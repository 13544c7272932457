"""The control law: cascade, clamps, tilt compensation, integrator hold, hover estimate,
quaternions; closed loop on a simple point-mass plant (no timing thresholds)."""

from __future__ import annotations

import math
import random

import pytest

from schemas.frames import euler_to_quat, quat_to_euler
from services.controller.altitude import (
    AltitudeController,
    AltitudeGains,
    G,
)


class PointMass:
    """Vertical point mass: thrust command (normalised) with a first-order motor lag."""

    def __init__(self, hover: float = 0.49, z: float = 0.0, lag_s: float = 0.05) -> None:
        self.hover = hover
        self.z = z
        self.vz = 0.0
        self.f = 0.0
        self.lag = lag_s

    def step(self, thrust: float, dt: float, tilt_cos: float = 1.0) -> None:
        for _ in range(4):
            h = dt / 4
            self.f += (thrust - self.f) * h / self.lag
            acc = G - G * self.f * tilt_cos / self.hover
            self.vz += acc * h
            self.z += self.vz * h
            if self.z > 0.0:  # ground at z = 0
                self.z, self.vz = 0.0, min(0.0, self.vz)


def fly(ctrl, plant, z_sp, seconds, dt=0.004, noise=0.0, rng=None, roll=0.0):
    rng = rng or random.Random(0)
    trace = []
    for k in range(round(seconds / dt)):
        out = ctrl.update(z_sp, plant.z + rng.gauss(0, noise), plant.vz + rng.gauss(0, 3 * noise), roll, 0.0, dt,
                          landed=plant.z >= 0.0 and plant.vz == 0.0 and k == 0)
        plant.step(out.thrust, dt, math.cos(roll))
        trace.append((k * dt, -plant.z, out))
    return trace


def test_outer_loop_sign_and_limits():
    c = AltitudeController()
    g = c.gains
    # 10 m below the setpoint (NED: setpoint more negative) -> climb, limited
    assert c.vz_setpoint(-10.0, 0.0) == pytest.approx(-g.climb_max_m_s)
    assert c.vz_setpoint(10.0, 0.0) == pytest.approx(g.descent_max_m_s)
    assert c.vz_setpoint(-0.1, 0.0) == pytest.approx(-g.z_kp_1_s * 0.1)


def test_thrust_is_hover_plus_u_and_clamped():
    c = AltitudeController(AltitudeGains(hover_thrust=0.5, hover_tau_s=0.0, vz_ki=0.0, vz_kd=0.0))
    out = c.update(0.0, 0.0, 0.0, 0.0, 0.0, 0.004)
    assert out.thrust == pytest.approx(0.5)
    out = c.update(-100.0, 0.0, 0.0, 0.0, 0.0, 0.004)  # far below: full climb demand
    assert out.thrust == pytest.approx(0.8)
    assert out.saturated == 1
    out = c.update(100.0, 0.0, 0.0, 0.0, 0.0, 0.004)  # far above: full descent demand
    assert out.thrust == pytest.approx(0.5 - c.gains.vz_kp * c.gains.descent_max_m_s)
    out = c.update(100.0, 0.0, -1.0, 0.0, 0.0, 0.004)  # ... while still climbing at 1 m/s
    assert out.thrust == pytest.approx(0.1)
    assert out.saturated == -1
    # vz setpoint -climb_max with vz 0: u = kp * climb_max (before clamping)
    c2 = AltitudeController(AltitudeGains(vz_kp=0.1, vz_ki=0.0, vz_kd=0.0, hover_tau_s=0.0))
    out = c2.update(-100.0, 0.0, 0.0, 0.0, 0.0, 0.004)
    assert out.thrust == pytest.approx(0.5 + 0.1 * 2.0)


def test_tilt_compensation_and_its_bound():
    c = AltitudeController(AltitudeGains(hover_thrust=0.5, hover_tau_s=0.0, vz_ki=0.0, vz_kd=0.0))
    out = c.update(0.0, 0.0, 0.0, math.radians(20), math.radians(10), 0.004)
    assert out.thrust == pytest.approx(0.5 / (math.cos(math.radians(20)) * math.cos(math.radians(10))))
    out = c.update(0.0, 0.0, 0.0, math.radians(80), 0.0, 0.004)
    assert out.thrust == pytest.approx(0.5 / 0.7)  # bounded at 1/tilt_cos_min


def test_integrator_held_when_landed_and_when_saturated():
    c = AltitudeController(AltitudeGains(hover_tau_s=0.0))
    for _ in range(500):
        c.update(-5.0, 0.0, 0.0, 0.0, 0.0, 0.004, landed=True)
    assert c.pid.integral == 0.0
    for _ in range(500):  # saturated high (full climb demand, vehicle not moving)
        c.update(-5.0, 0.0, 0.0, 0.0, 0.0, 0.004)
    assert c.pid.integral < 0.01


def test_hover_estimate_converges_to_true_hover_and_integrator_empties():
    c = AltitudeController(AltitudeGains(hover_thrust=0.6))
    plant = PointMass(hover=0.42, z=-3.0)
    plant.f = 0.42
    fly(c, plant, -3.0, 40.0)
    assert c.hover == pytest.approx(0.42, abs=0.01)
    assert abs(c.pid.integral) < 0.01
    assert -plant.z == pytest.approx(3.0, abs=0.02)


def test_hover_estimate_survives_reset():
    c = AltitudeController(AltitudeGains(hover_thrust=0.6))
    plant = PointMass(hover=0.45, z=-2.0)
    plant.f = 0.45
    fly(c, plant, -2.0, 30.0)
    h = c.hover
    c.reset(0.0)
    assert c.hover == h
    assert c.pid.integral == 0.0


def test_closed_loop_step_no_overshoot_and_settles():
    c = AltitudeController(AltitudeGains(hover_thrust=0.5))
    plant = PointMass(hover=0.49, z=-2.0)
    plant.f = 0.49
    trace = fly(c, plant, -5.0, 12.0)
    alts = [a for _, a, _ in trace]
    assert max(alts) < 5.0 + 0.05 * 3.0
    assert alts[-1] == pytest.approx(5.0, abs=0.02)
    # thrust never outside the clamp
    assert all(0.1 <= o.thrust <= 0.8 for _, _, o in trace)


def test_closed_loop_takeoff_from_ground_and_with_noise():
    c = AltitudeController()
    plant = PointMass(hover=0.49, z=0.0)
    trace = fly(c, plant, -2.0, 15.0, noise=0.01, rng=random.Random(3))
    tail = [a for t, a, _ in trace if t > 10.0]
    rms = math.sqrt(sum((a - 2.0) ** 2 for a in tail) / len(tail))
    assert rms < 0.05


def test_closed_loop_holds_altitude_while_tilted():
    c = AltitudeController()
    plant = PointMass(hover=0.49, z=-3.0)
    plant.f = 0.49
    trace = fly(c, plant, -3.0, 10.0, roll=math.radians(15))
    assert trace[-1][1] == pytest.approx(3.0, abs=0.03)


def test_velocity_override_for_landing():
    c = AltitudeController()
    out = c.update(None, -3.0, 0.0, 0.0, 0.0, 0.004, vz_sp_override_ned_m_s=0.5)
    assert out.vz_sp_ned_m_s == 0.5
    assert out.thrust < c.gains.hover_thrust  # descend: less thrust


def test_non_finite_inputs_rejected():
    c = AltitudeController()
    with pytest.raises(ValueError, match="not finite"):
        c.update(-1.0, math.nan, 0.0, 0.0, 0.0, 0.004)
    with pytest.raises(ValueError, match="setpoint"):
        c.update(math.inf, 0.0, 0.0, 0.0, 0.0, 0.004)
    with pytest.raises(ValueError, match="hover thrust"):
        AltitudeController(AltitudeGains(hover_thrust=0.9))


@pytest.mark.parametrize("rpy", [(0.0, 0.0, 0.0), (0.1, -0.2, 0.3), (-0.5, 0.4, -2.5), (0.0, 0.0, math.pi / 2)])
def test_quaternion_roundtrip_and_unit_norm(rpy):
    q = euler_to_quat(*rpy)
    assert math.fsum(v * v for v in q) == pytest.approx(1.0)
    assert quat_to_euler(*q) == pytest.approx(rpy, abs=1e-9)


def test_quaternion_known_values():
    assert euler_to_quat(0, 0, 0) == pytest.approx((1, 0, 0, 0))
    s = math.sqrt(0.5)
    assert euler_to_quat(math.pi / 2, 0, 0) == pytest.approx((s, s, 0, 0))  # roll right about x
    assert euler_to_quat(0, 0, math.pi / 2) == pytest.approx((s, 0, 0, s))  # yaw to east about z
