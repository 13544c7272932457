"""The control law: cascade, clamps, tilt compensation, integrator hold, hover estimate, the
acceleration-unit gains (the former thrust-unit law reproduced on the vehicle it was tuned for,
the same loop on any other), the identified hover thrust as a hint, quaternions; closed loop on
a simple point-mass plant (no timing thresholds)."""

from __future__ import annotations

import math
import random

import pytest

from schemas.frames import euler_to_quat, quat_to_euler
from services.controller.altitude import (
    LEGACY_HOVER_THRUST,
    AltitudeController,
    AltitudeGains,
    G,
)
from services.controller.pid import PID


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
    # hover (1 + a / g) with a = -kp descent_max: at hover 0.5 the former 0.30 thrust per m/s
    assert out.thrust == pytest.approx(0.5 * (1.0 - c.gains.vz_p_acc_1_s * c.gains.descent_max_m_s / G))
    assert out.thrust == pytest.approx(0.5 - 0.30 * c.gains.descent_max_m_s)
    out = c.update(100.0, 0.0, -1.0, 0.0, 0.0, 0.004)  # ... while still climbing at 1 m/s
    assert out.thrust == pytest.approx(0.1)
    assert out.saturated == -1
    # vz setpoint -climb_max with vz 0: u = kp * climb_max (before clamping)
    # (the former thrust-unit names, as a parameter file of before sets them: at hover 0.5 the same)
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
    assert c.pid.integral < 0.01 * G / 0.5  # (m/s^2: 0.01 of thrust at hover 0.5)


def test_hover_estimate_converges_to_true_hover_and_integrator_empties():
    c = AltitudeController(AltitudeGains(hover_thrust=0.6))
    plant = PointMass(hover=0.42, z=-3.0)
    plant.f = 0.42
    fly(c, plant, -3.0, 40.0)
    assert c.hover == pytest.approx(0.42, abs=0.01)
    assert abs(c.pid.integral) < 0.01 * G / 0.42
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


class FormerLaw:
    """The law as it was (thrust units, ``thrust = hover + u``, the PID's limits the thrust clamp
    minus the hover, the integrator moved into the hover with hover_tau_s), written out here to
    compare against."""

    def __init__(self, hover: float = 0.5, kp: float = 0.30, ki: float = 0.20, kd: float = 0.005,
                 i_limit: float = 0.25, hover_tau_s: float = 4.0) -> None:
        self.g = AltitudeGains()
        self.hover = hover
        self.tau = hover_tau_s
        self.pid = PID(kp, ki, kd, out_min=0.1 - hover, out_max=0.8 - hover, i_limit=i_limit, d_tau_s=0.05)

    def update(self, z_sp, z, vz, roll, pitch, dt):
        g = self.g
        vz_sp = max(-g.climb_max_m_s, min(g.descent_max_m_s, g.z_kp_1_s * (z_sp - z)))
        tilt = max(g.tilt_cos_min, math.cos(roll) * math.cos(pitch))
        self.pid.set_limits(0.1 * tilt - self.hover, 0.8 * tilt - self.hover)
        u = self.pid.update(-vz_sp, -vz, dt)
        raw = (self.hover + u) / tilt
        thrust = min(0.8, max(0.1, raw))
        if self.tau > 0 and 0.1 < raw < 0.8:
            want = self.pid.integral * min(1.0, dt / self.tau)
            new = min(g.hover_max, max(g.hover_min, self.hover + want))
            self.pid.transfer_integral(new - self.hover)
            self.hover = new
        return thrust


@pytest.mark.parametrize("hover_tau_s", [0.0, 4.0])
def test_the_acceleration_gains_fly_the_former_loop_at_its_hover_thrust(hover_tau_s):
    """The gains in m/s^2 are the former thrust-unit ones times g / 0.5: on a vehicle hovering at
    0.5 (the former law's tuning; SIH's default vehicle hovers at 0.49) the law commands the same
    thrust as the former one, step by step, through a climb, a step down, a tilt and saturation,
    closed around the same plant; with the adaptive hover on (its estimate moving about 0.5, and
    the loop's gain with it, as it should) the same flight within a few millimetres."""
    assert LEGACY_HOVER_THRUST == 0.5
    new = AltitudeController(AltitudeGains(hover_tau_s=hover_tau_s))
    old = FormerLaw(hover_tau_s=hover_tau_s)
    plants = (PointMass(hover=0.5), PointMass(hover=0.5))
    rng = random.Random(4)
    dt = 0.004
    for k in range(round(20.0 / dt)):
        t = k * dt
        z_sp = -5.0 if t < 10.0 else -2.0
        roll = math.radians(12.0) if 6.0 < t < 8.0 else 0.0
        n_z, n_v = rng.gauss(0, 0.01), rng.gauss(0, 0.03)
        a = new.update(z_sp, plants[0].z + n_z, plants[0].vz + n_v, roll, 0.0, dt).thrust
        b = old.update(z_sp, plants[1].z + n_z, plants[1].vz + n_v, roll, 0.0, dt)
        if hover_tau_s == 0.0:
            assert a == pytest.approx(b, abs=1e-9), t
        plants[0].step(a, dt, math.cos(roll))
        plants[1].step(b, dt, math.cos(roll))
        assert plants[0].z == pytest.approx(plants[1].z, abs=1e-6 if hover_tau_s == 0.0 else 0.005), t
    assert new.hover == pytest.approx(old.hover, abs=1e-9 if hover_tau_s == 0.0 else 0.005)


def _step_response(hover: float, hint: float | None = None, gains: AltitudeGains | None = None,
                   to_m: float = 5.0) -> list[float]:
    """Hold 2 m on a vehicle hovering at ``hover`` (the law's hover estimate there), then a step to
    ``to_m``: the altitude, one sample per step."""
    c = AltitudeController(gains or AltitudeGains(hover_thrust=min(max(hover, 0.15), 0.75), hover_tau_s=0.0))
    plant = PointMass(hover=hover, z=-2.0)
    plant.f = hover
    alts = []
    for _ in range(round(8.0 / 0.004)):
        out = c.update(-to_m, plant.z, plant.vz, 0.0, 0.0, 0.004, hover_thrust_hint=hint)
        plant.step(out.thrust, 0.004)
        alts.append(-plant.z)
    return alts


def test_the_loop_is_the_same_on_every_vehicle():
    """In acceleration units, with the hover thrust known, a light vehicle (hovering at 0.25) and
    a heavy one (0.65) answer a step (0.15 m: inside every vehicle's collective range) as the
    reference (0.5) does: the same trajectory. The former thrust-unit law (its gains fixed in
    thrust) did not: its loop gain went with 1 / hover."""
    ref = _step_response(0.5, to_m=2.15)
    for hover in (0.25, 0.65):
        alts = _step_response(hover, to_m=2.15)
        assert max(abs(a - b) for a, b in zip(alts, ref, strict=True)) < 1e-3, hover
    # the former law at hover 0.25: twice the reference's loop gain, another trajectory
    old = FormerLaw(hover=0.25, hover_tau_s=0.0)
    plant = PointMass(hover=0.25, z=-2.0)
    plant.f = 0.25
    former = []
    for _ in range(round(8.0 / 0.004)):
        plant.step(old.update(-2.15, plant.z, plant.vz, 0.0, 0.0, 0.004), 0.004)
        former.append(-plant.z)
    assert max(abs(a - b) for a, b in zip(former, ref, strict=True)) > 0.01


def test_the_hover_hint_is_taken_bumplessly_and_the_adaptive_estimate_rests():
    """A hint replaces the hover estimate without a jump in thrust (the integrator gives up what
    the new hover supplies); while hinted, the integrator is not moved into the hover; without a
    hint again, the adaptive estimate carries on from the hinted value."""
    c = AltitudeController(AltitudeGains(hover_thrust=0.5))
    plant = PointMass(hover=0.7, z=-3.0)
    plant.f = 0.7
    out = None
    for _ in range(round(3.0 / 0.004)):  # the integrator winds up to carry the heavier vehicle
        out = c.update(-3.0, plant.z, plant.vz, 0.0, 0.0, 0.004)
        plant.step(out.thrust, 0.004)
    before = out.thrust
    assert c.hover < 0.7 and c.pid.integral > 0.0
    hinted = c.update(-3.0, plant.z, plant.vz, 0.0, 0.0, 0.004, hover_thrust_hint=0.7)
    assert c.hover == 0.7 and c.hinted
    assert hinted.thrust == pytest.approx(before, abs=0.01)  # no bump
    for _ in range(round(5.0 / 0.004)):
        out = c.update(-3.0, plant.z, plant.vz, 0.0, 0.0, 0.004, hover_thrust_hint=0.7)
        plant.step(out.thrust, 0.004)
    assert c.hover == 0.7 and abs(c.pid.integral) < 0.05  # the hint carries the weight
    assert -plant.z == pytest.approx(3.0, abs=0.02)
    out = c.update(-3.0, plant.z, plant.vz, 0.0, 0.0, 0.004, hover_thrust_hint=math.nan)
    assert not c.hinted and c.hover == pytest.approx(0.7, abs=1e-3)
    # out of the hover bounds: clamped
    c.update(-3.0, plant.z, plant.vz, 0.0, 0.0, 0.004, hover_thrust_hint=0.95)
    assert c.hover == c.gains.hover_max


def test_a_hinted_heavy_vehicle_steps_as_the_reference_does():
    """A vehicle hovering at 0.7 whose law starts at the default 0.5: with the identified hover
    thrust hinted, the 3 m step is the reference's (its collective headroom to 0.8 permitting)."""
    ref = _step_response(0.5)
    alts = _step_response(0.7, hint=0.7, gains=AltitudeGains(hover_thrust=0.5, hover_tau_s=4.0))
    assert max(alts) < 5.0 + 0.05 * 3.0
    assert alts[-1] == pytest.approx(ref[-1], abs=0.02)


def test_the_former_gain_names_are_converted_and_checked():
    g = AltitudeGains(vz_kp=0.4, vz_ki=0.1, vz_kd=0.0, i_limit=0.2)
    kp, ki, kd, ilim = g.accel_gains()
    assert (kp, ki, kd, ilim) == pytest.approx((0.4 * G / 0.5, 0.1 * G / 0.5, 0.0, 0.2 * G / 0.5))
    assert AltitudeGains().accel_gains() == pytest.approx((0.30 * G / 0.5, 0.20 * G / 0.5, 0.005 * G / 0.5,
                                                          0.25 * G / 0.5))
    with pytest.raises(ValueError, match="vz_kp"):
        AltitudeController(AltitudeGains(vz_kp=-0.1))
