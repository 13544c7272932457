"""The sim's models against PX4 SIH's numbers (pure: no processes): the emulated EKF2's error, the
land detector, LAND mode, the equations of motion. The long runs are in
tests/flight/test_sim_fidelity.py; the side-by-side flight with real PX4 is
tests/flight/test_px4_fidelity.py."""

from __future__ import annotations

import math

import pytest

from schemas.messages import StatusText
from services.sim.batch import BatchSim
from services.sim.dynamics import Plant
from services.sim.ekf2_model import EKF2_SIH_REFERENCE, local_position_error_stats
from services.sim.params import SimParams

ACCEPTED, REJECTED = 0, 1


def _texts(msgs) -> list[tuple[int, str]]:
    return [(m.t_us, m.text) for m in msgs if isinstance(m, StatusText)]


def _hover_then_touch_down(sim: BatchSim, thrust_after: float) -> list:
    sim.set_attitude_target((1, 0, 0, 0), thrust=0.7)
    assert sim.command("set_mode", mode="OFFBOARD")[0] == ACCEPTED
    assert sim.command("arm")[0] == ACCEPTED
    msgs = []
    for _ in range(100):  # climb 1 s
        sim.set_attitude_target((1, 0, 0, 0), thrust=0.7)
        msgs += sim.step(10)
    for _ in range(600):  # below hover thrust (0.49): down, and resting on the ground at 0.45
        sim.set_attitude_target((1, 0, 0, 0), thrust=thrust_after)
        msgs += sim.step(10)
    return msgs


def _sih_quadx(u_sp_at, seconds: float, hover: float, z0: float = -10.0, dt: float = 0.004):
    """PX4 SIH's quadrotor equations as sih.cpp writes them (read_motors, generate_force_and_torques,
    equations_of_motion; the flat-earth part: no ECEF, Coriolis or transport rate), at SIH's 250 Hz.
    Returns [(t, position, velocity, (roll, pitch, yaw))]."""
    import numpy as np

    from schemas.frames import quat_to_euler

    p = SimParams()
    t_max, q_max, l_roll, l_pitch = p.max_thrust_n, p.max_yaw_torque_nm, p.arm_roll_m, p.arm_pitch_m
    inertia = np.diag([p.ixx_kg_m2, p.iyy_kg_m2, p.izz_kg_m2])
    inv_i = np.linalg.inv(inertia)
    u = np.full(4, hover)
    pos, vel, w = np.array([0.0, 0.0, z0]), np.zeros(3), np.zeros(3)
    q = np.array([1.0, 0.0, 0.0, 0.0])

    def rot(q):
        a, b, c, d = q
        return np.array([[1 - 2 * (c * c + d * d), 2 * (b * c - a * d), 2 * (b * d + a * c)],
                         [2 * (b * c + a * d), 1 - 2 * (b * b + d * d), 2 * (c * d - a * b)],
                         [2 * (b * d - a * c), 2 * (c * d + a * b), 1 - 2 * (b * b + c * c)]])

    out = []
    for k in range(round(seconds / dt)):
        t = k * dt
        u = u + dt / p.motor_tau_s * (np.array(u_sp_at(t)) - u)
        thrust_b = np.array([0.0, 0.0, -t_max * u.sum()])
        torque_b = np.array([l_roll * t_max * (-u[0] + u[1] + u[2] - u[3]),
                             l_pitch * t_max * (u[0] - u[1] + u[2] - u[3]),
                             q_max * (u[0] + u[1] - u[2] - u[3])])
        force = -p.drag_n_per_m_s * vel + rot(q) @ thrust_b + np.array([0.0, 0.0, p.mass_kg * p.gravity_m_s2])
        acc = force / p.mass_kg
        v_prev = vel
        vel = vel + acc * dt
        pos = pos + (vel + v_prev) * 0.5 * dt
        angle = np.linalg.norm(w * dt)  # q = q * AxisAngle(w dt)
        axis = w / np.linalg.norm(w) if angle > 0 else np.zeros(3)
        dq = np.array([math.cos(angle / 2), *(axis * math.sin(angle / 2))])
        a1, b1, c1, d1 = q
        a2, b2, c2, d2 = dq
        q = np.array([a1 * a2 - b1 * b2 - c1 * c2 - d1 * d2, a1 * b2 + b1 * a2 + c1 * d2 - d1 * c2,
                      a1 * c2 - b1 * d2 + c1 * a2 + d1 * b2, a1 * d2 + b1 * c2 - c1 * b2 + d1 * a2])
        q = q / np.linalg.norm(q)
        w_dot = inv_i @ (torque_b - p.angular_damping_nm_per_rad_s * w - np.cross(w, inertia @ w))
        w = np.clip(w + w_dot * dt, -6 * math.pi, 6 * math.pi)
        out.append((t + dt, pos.copy(), vel.copy(), quat_to_euler(*q)))
    return out


def test_emulated_ekf2_errs_like_ekf2_on_real_px4_sih_within_30_percent():
    model = local_position_error_stats(seeds=20)
    ref = EKF2_SIH_REFERENCE
    for stat in ("abs_mean_m", "rms_m", "worst_m"):
        for axis in range(3):
            assert model[stat][axis] == pytest.approx(ref[stat][axis], rel=0.30), (stat, axis, model[stat])
    assert model["vz_rms_m_s"] == pytest.approx(ref["vz_rms_m_s"], rel=0.30)


def test_land_detector_refuses_disarm_until_thrust_is_cut_then_lands_in_three_stages():
    sim = BatchSim(seed=2, boot_arming_delay_s=0.2)
    sim.run_for(0.3)
    msgs = _hover_then_touch_down(sim, thrust_after=0.45)
    assert "Takeoff detected" in [t for _, t in _texts(msgs)]
    assert sim.truth.on_ground and sim.armed
    # on the ground but still at 0.45 thrust: not even ground contact (above 30 % of the way to hover)
    assert sim.command("disarm") == (REJECTED, ["Disarming denied: not landed"])
    ap = sim.autopilot
    assert not ap.ground_contact and not ap.maybe_landed and ap.in_air
    cut_us = sim.time_us
    msgs = []
    while sim.time_us - cut_us < 2_000_000 and not ap.maybe_landed:
        sim.set_attitude_target((1, 0, 0, 0), thrust=0.0)
        msgs += sim.step(10)
    maybe_s = (sim.time_us - cut_us) * 1e-6
    assert 0.6 <= maybe_s <= 1.0, maybe_s  # ground contact, then maybe landed: 1/3 s each (and a 50 Hz tick)
    assert sim.command("disarm")[0] == ACCEPTED and not sim.armed  # maybe landed is enough to disarm


def test_px4_land_mode_lands_after_its_stages_and_auto_disarms():
    sim = BatchSim(seed=4, boot_arming_delay_s=0.2)
    sim.run_for(0.3)
    sim.set_position_target(0.0, 0.0, -2.0)
    assert sim.command("set_mode", mode="OFFBOARD")[0] == ACCEPTED
    assert sim.command("arm")[0] == ACCEPTED
    for _ in range(80):
        sim.set_position_target(0.0, 0.0, -2.0)
        sim.step(50)
    assert sim.command("land")[0] == ACCEPTED
    msgs = []
    touchdown_us = None
    while sim.armed and sim.time_us < 40_000_000:
        msgs += sim.step(10)
        if touchdown_us is None and sim.truth.on_ground:
            touchdown_us = sim.time_us
    texts = _texts(msgs)
    landed_us = next(t for t, x in texts if x == "Landing detected")
    disarmed_us = next(t for t, x in texts if x == "Disarmed by landing")
    # LAND's descent has to wind its thrust down below 30-60 % of the way to hover, then to minimal
    # thrust: at least the three 1/3-s stages after the touchdown
    assert touchdown_us is not None and landed_us - touchdown_us >= 1_000_000
    assert disarmed_us - landed_us == pytest.approx(2_000_000, abs=40_000)  # COM_DISARM_LAND


def test_plant_flies_like_sihs_equations_of_motion():
    """The same motor commands into our plant (1 kHz) and into SIH's equations (250 Hz): a climb,
    a roll doublet, a yaw push. Same trajectory, so the same controller gains give the same step
    response (bench/report_fidelity.py shows it in closed loop on real PX4)."""
    p = SimParams()
    hover = p.hover_thrust()
    assert hover == pytest.approx(0.49, abs=0.005)  # PX4 SIH hovers at 0.491 (measured)

    def u_sp_at(t):
        if 0.5 <= t < 1.0:
            return [hover + 0.1] * 4  # climb
        if 1.0 <= t < 1.2:
            return [hover - 0.02, hover + 0.02, hover + 0.02, hover - 0.02]  # roll right
        if 1.2 <= t < 1.4:
            return [hover + 0.02, hover - 0.02, hover - 0.02, hover + 0.02]  # and back
        if 1.6 <= t < 1.9:
            return [hover + 0.03, hover + 0.03, hover - 0.03, hover - 0.03]  # yaw
        return [hover] * 4

    ref = _sih_quadx(u_sp_at, 3.0, hover)
    pl = Plant(p)
    pl.reset(position_ned=(0.0, 0.0, -10.0))
    pl.t0 = pl.t1 = pl.t2 = pl.t3 = hover * p.max_thrust_n  # motors already at hover
    pl.on_ground = False
    worst_pos = worst_att = 0.0
    for t, pos, _vel, att in ref:
        # the command SIH used for this 4 ms step, held for our 4 physics steps
        pl.set_motors(*u_sp_at(t - 0.004))
        pl.integrate(4)
        worst_pos = max(worst_pos, math.dist((pl.x, pl.y, pl.z), pos))
        r, pt, y = pl.euler()
        dyaw = (y - att[2] + math.pi) % (2 * math.pi) - math.pi
        worst_att = max(worst_att, abs(r - att[0]), abs(pt - att[1]), abs(dyaw))
    _t, pos, _vel, att = ref[-1]
    assert pos[2] < -10.5 and abs(att[0]) > 0.01 and abs(att[2]) > 0.05  # it did climb, roll and yaw
    assert abs(pos[1]) > 0.3  # the roll moved it sideways
    # measured: 2.5 mm and 0.03 deg apart (integration at 1 kHz against SIH's 250 Hz)
    assert worst_pos < 0.01  # m, over a 3 s flight that climbs ~1 m and drifts 0.7 m sideways
    assert worst_att < math.radians(0.2)
