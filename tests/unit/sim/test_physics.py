"""Plant and sensor physics of services/sim (pure core, no I/O)."""

from __future__ import annotations

import math

import pytest

from schemas.frames import euler_to_quat, quat_to_euler
from schemas.messages import ImuSample
from services.sim.batch import BatchSim
from services.sim.dynamics import Plant, Wind
from services.sim.mixer import mix
from services.sim.params import G, SimParams
from services.sim.sensors import Sensors


def _drop_and_integrate_imu(height_m: float) -> tuple[float, int, Plant]:
    p = SimParams()
    pl = Plant(p)
    pl.reset(position_ned=(0.0, 0.0, -height_m))
    s = Sensors(p, noise=0.0)
    dt = 0.004
    s.imu(pl, 0, dt)  # first sample: the reference velocity
    vz_integrated, clipped = 0.0, 0
    for i in range(1, 300):
        pl.integrate(4)  # 1 kHz physics, 250 Hz IMU
        sample = s.imu(pl, i * 4000, dt)
        vz_integrated += (sample[3] + G) * dt  # level body: FRD z is NED z
        clipped |= sample[7]
    return vz_integrated, clipped, pl


def test_hover_equilibrium_at_mg():
    p = SimParams()
    hover = p.hover_thrust()
    assert hover == pytest.approx(p.mass_kg * G / (4 * p.max_thrust_n))
    assert 0.48 < hover < 0.50
    pl = Plant(p)
    pl.reset(position_ned=(0.0, 0.0, -10.0))
    # start with the rotors already at hover thrust (no spin-up transient)
    pl.t0 = pl.t1 = pl.t2 = pl.t3 = hover * p.max_thrust_n
    pl.set_motors(hover, hover, hover, hover)
    pl.integrate(5000)
    assert pl.z == pytest.approx(-10.0, abs=1e-6)
    assert abs(pl.vz) < 1e-6
    assert not pl.on_ground
    # 2 % more thrust climbs, 2 % less descends
    for k, sign in ((1.02, -1), (0.98, 1)):
        pl.reset(position_ned=(0.0, 0.0, -10.0))
        pl.t0 = pl.t1 = pl.t2 = pl.t3 = hover * k * p.max_thrust_n
        pl.set_motors(*(hover * k,) * 4)
        pl.integrate(1000)
        assert sign * pl.vz > 0.1


def test_free_fall_reads_zero_specific_force():
    p = SimParams()
    pl = Plant(p)
    pl.reset(position_ned=(0.0, 0.0, -100.0))
    pl.integrate(300)
    assert pl.vz == pytest.approx(G * (1 - math.exp(-0.3)), rel=0.01)  # falling, linear drag tau = m/kd = 1 s
    # only drag acts on the body: |f| = drag * v / m, nowhere near g
    f = pl.specific_force_frd()
    assert math.sqrt(sum(v * v for v in f)) == pytest.approx(p.drag_n_per_m_s * pl.vz / p.mass_kg, rel=0.01)
    # without drag it reads exactly zero
    p0 = SimParams(drag_n_per_m_s=0.0)
    pl0 = Plant(p0)
    pl0.reset(position_ned=(0.0, 0.0, -100.0))
    pl0.integrate(300)
    assert max(abs(v) for v in pl0.specific_force_frd()) < 1e-9
    # and the noiseless IMU says so too
    s = Sensors(p0, noise=0.0)
    sample = s.imu(pl0, 0, 0.004)
    assert max(abs(v) for v in sample[1:4]) < 1e-9


def test_resting_reads_minus_g_without_sinking_or_bouncing():
    sim = BatchSim(seed=3, noise=0.0)
    msgs = sim.run_for(2.0)
    imu = [m for m in msgs if isinstance(m, ImuSample)]
    assert len(imu) == 500  # 250 Hz
    for m in imu:
        assert m.accel_m_s2[2] == pytest.approx(-G, abs=1e-9)
        assert abs(m.accel_m_s2[0]) < 1e-9 and abs(m.accel_m_s2[1]) < 1e-9
    t = sim.truth
    assert t.on_ground and t.position_ned_m[2] == 0.0 and t.velocity_ned_m_s == (0.0, 0.0, 0.0)
    # with noise: mean about -g, spread about the configured noise
    sim = BatchSim(seed=3)
    imu = [m for m in sim.run_for(2.0) if isinstance(m, ImuSample)]
    az = [m.accel_m_s2[2] for m in imu]
    mean = sum(az) / len(az)
    std = math.sqrt(sum((a - mean) ** 2 for a in az) / len(az))
    assert mean == pytest.approx(-G, abs=0.15)
    assert 0.02 < std < 0.1


def test_dropped_plant_lands_and_rests():
    p = SimParams()
    pl = Plant(p)
    pl.reset(position_ned=(0.0, 0.0, -2.0))
    pl.integrate(3000)
    assert pl.on_ground and pl.z == 0.0 and pl.vz == 0.0
    pl.integrate(1000)
    assert pl.on_ground and pl.z == 0.0


def test_a_tilted_landing_keeps_its_attitude_on_the_ground_as_sih_does():
    """PX4 SIH's fake ground zeroes the velocity and the body rates and leaves the attitude alone
    (simulator_sih/sih.cpp): a vehicle landing tilted stays tilted; levelling it would turn it
    without a rate the gyro could see."""
    pl = Plant(SimParams())
    pl.reset(position_ned=(0.0, 0.0, -1.0))
    pl.qw, pl.qx, pl.qy, pl.qz = euler_to_quat(math.radians(20.0), math.radians(-10.0), 0.3)
    pl.integrate(3000)
    assert pl.on_ground and pl.z == 0.0
    roll, pitch, yaw = quat_to_euler(pl.qw, pl.qx, pl.qy, pl.qz)
    assert (pl.wx, pl.wy, pl.wz) == (0.0, 0.0, 0.0)
    pl.integrate(1000)
    assert quat_to_euler(pl.qw, pl.qx, pl.qy, pl.qz) == (roll, pitch, yaw)
    assert abs(roll) > math.radians(5.0) and abs(pitch) > math.radians(2.0)  # not levelled


def test_imu_reads_the_mean_specific_force_so_the_touchdown_impulse_is_there():
    """Integrating the IMU's vertical specific force (plus g) gives the true velocity change,
    through a landing too: the impulse that stops the vehicle is not lost between samples."""
    vz_integrated, clipped, pl = _drop_and_integrate_imu(0.01)  # lands at about 0.44 m/s
    assert pl.on_ground and pl.vz == 0.0
    assert clipped == 0
    assert vz_integrated == pytest.approx(0.0, abs=1e-9)
    # A hard landing exceeds the accelerometer's range: flagged as clipping, as a real IMU would.
    _, clipped, pl = _drop_and_integrate_imu(0.5)
    assert pl.on_ground and clipped & 4


def test_positive_roll_torque_rotates_right_wing_down():
    p = SimParams()
    pl = Plant(p)
    pl.reset(position_ned=(0.0, 0.0, -10.0))
    h = p.hover_thrust()
    u = mix(h, 0.1, 0.0, 0.0)  # positive roll torque through the mixer
    assert u[1] > u[0] and u[2] > u[3]  # left motors (rear-left, front-left) push harder
    pl.set_motors(*u)
    pl.integrate(200)
    roll, pitch, _ = pl.euler()
    assert pl.wx > 0 and roll > 0.01 and abs(pitch) < 1e-6
    # right wing down: body +y (right) now points down in NED (positive z component)
    qw, qx, qy, qz = pl.qw, pl.qx, pl.qy, pl.qz
    right_down = 2 * (qy * qz + qw * qx)
    assert right_down > 0
    # positive pitch torque: nose up (body +x gets a negative NED z component)
    pl.reset(position_ned=(0.0, 0.0, -10.0))
    pl.set_motors(*mix(h, 0.0, 0.1, 0.0))
    pl.integrate(200)
    assert pl.euler()[1] > 0.01
    assert 2 * (pl.qx * pl.qz - pl.qw * pl.qy) < 0  # body +x (nose) points up: negative NED z
    # positive yaw torque: clockwise seen from above (yaw increases)
    pl.reset(position_ned=(0.0, 0.0, -10.0))
    pl.set_motors(*mix(h, 0.0, 0.0, 0.1))
    pl.integrate(500)
    assert pl.euler()[2] > 0.001


def test_roll_setpoint_in_offboard_banks_right_and_drifts_east():
    sim = BatchSim(seed=1, boot_arming_delay_s=0.2, noise=0.0)
    sim.run_for(0.3)
    sim.set_attitude_target((1, 0, 0, 0), thrust=0.6)
    assert sim.command("set_mode", mode="OFFBOARD")[0] == 0
    assert sim.command("arm")[0] == 0
    for _ in range(100):
        sim.set_attitude_target((1, 0, 0, 0), thrust=0.6)
        sim.step(10)
    q = euler_to_quat(0.3, 0.0, 0.0)
    for _ in range(100):
        sim.set_attitude_target(q, thrust=0.6)
        sim.step(10)
    t = sim.truth
    assert t.roll_rad == pytest.approx(0.3, abs=0.03)
    assert abs(t.pitch_rad) < 0.01
    assert t.velocity_ned_m_s[1] > 0.5  # right wing down -> moves to the right (east at yaw 0)


def test_thrust_075_climbs_about_4_5_m_s():
    sim = BatchSim(seed=2, boot_arming_delay_s=0.2)
    sim.run_for(0.3)
    sim.set_attitude_target((1, 0, 0, 0), thrust=0.75)
    sim.command("set_mode", mode="OFFBOARD")
    assert sim.command("arm")[0] == 0
    for _ in range(100):  # 2 s at 50 Hz
        sim.set_attitude_target((1, 0, 0, 0), thrust=0.75)
        sim.step(20)
    vz = sim.truth.velocity_ned_m_s[2]
    assert -4.9 < vz < -4.1
    for _ in range(250):  # terminal: (15 N - m g) / drag = 5.2 m/s
        sim.set_attitude_target((1, 0, 0, 0), thrust=0.75)
        sim.step(20)
    assert sim.truth.velocity_ned_m_s[2] == pytest.approx(-(20 * 0.75 - G) / 1.0, abs=0.1)


def test_imu_clipping_flags_and_range():
    p = SimParams(accel_range_m_s2=5.0)
    pl = Plant(p)
    s = Sensors(p, noise=0.0)
    sample = s.imu(pl, 0, 0.004)  # on the ground: z reads -g, beyond the 5 m/s^2 range
    assert sample[3] == -5.0 and sample[7] == 4 and sample[8] == 0
    p = SimParams(gyro_range_rad_s=1.0)
    pl = Plant(p)
    pl.reset(position_ned=(0, 0, -5))
    pl.wx = 2.0
    sample = Sensors(p, noise=0.0).imu(pl, 0, 0.004)
    assert sample[4] == 1.0 and sample[8] == 1


def test_deterministic_per_seed_and_different_across_seeds():
    def run(seed):
        sim = BatchSim(seed=seed, wind={"mean_ned_m_s": (1.0, 0.0, 0.0), "gust_std_m_s": 0.5})
        msgs = sim.run_for(0.5)
        return [m.accel_m_s2 for m in msgs if isinstance(m, ImuSample)]

    assert run(7) == run(7)
    assert run(7) != run(8)


def test_imu_noise_does_not_depend_on_other_outputs_or_their_rates():
    """Each sensor has its own generator: reading the estimate outputs (or reading them more
    often, as a higher LOCAL_POSITION_NED / ATTITUDE stream rate does) leaves the IMU alone."""

    def imu(outputs):
        sim = BatchSim(seed=5, outputs=outputs)
        return [(m.accel_m_s2, m.gyro_rad_s) for m in sim.run_for(0.5) if isinstance(m, ImuSample)]

    ref = imu({"imu"})
    assert len(ref) == 125
    assert imu(None) == ref  # every output
    assert imu({"imu", "local_position", "attitude", "baro"}) == ref
    p = SimParams()
    a, b = Sensors(p, seed=5), Sensors(p, seed=5)
    pl = Plant(p)
    seq_a, seq_b = [], []
    for k in range(50):
        t = 4000 * (k + 1)
        seq_a.append(a.imu(pl, t, 0.004))
        for _ in range(3):  # b's other outputs read 3x as often
            b.local_position(pl, t)
            b.attitude(pl, t)
            b.baro(pl, 0.02)
        seq_b.append(b.imu(pl, t, 0.004))
    assert seq_a == seq_b
    # the attitude estimate error evolves on the sim clock: two reads at one time agree
    assert b.attitude(pl, 999_000) == b.attitude(pl, 999_000)


def test_wind_pushes_a_free_body_downwind():
    p = SimParams(wind_ned_m_s=(3.0, 0.0, 0.0))
    pl = Plant(p, Wind((3.0, 0.0, 0.0)))
    pl.reset(position_ned=(0.0, 0.0, -50.0))
    pl.integrate(2000)
    assert pl.vx > 1.0


def test_quaternion_euler_round_trip():
    for r, p, y in ((0.1, -0.2, 0.3), (-1.0, 0.5, -2.5), (0.0, 0.0, math.pi - 0.01)):
        assert quat_to_euler(*euler_to_quat(r, p, y)) == pytest.approx((r, p, y), abs=1e-9)


def test_params_file_overrides(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text('mass_kg = 1.5\nwind_ned_m_s = [1, 2, 0]\n[px4]\nCOM_OF_LOSS_T = 0.5\n')
    p = SimParams.from_file(f)
    assert p.mass_kg == 1.5 and p.wind_ned_m_s == (1.0, 2.0, 0.0) and p.px4["COM_OF_LOSS_T"] == 0.5
    assert p.px4["NAV_RCL_ACT"] == 2
    j = tmp_path / "p.json"
    j.write_text('{"imu_hz": 500, "COM_DISARM_LAND": 1.0}')
    p = SimParams.from_file(j)
    assert p.imu_hz == 500 and p.px4["COM_DISARM_LAND"] == 1.0
    with pytest.raises(ValueError, match="unknown sim parameter"):
        SimParams.from_mapping({"nope": 1})
    with pytest.raises(ValueError, match="unknown PX4 parameter"):
        SimParams.from_mapping({"px4": {"NOPE": 1}})
    with pytest.raises(ValueError, match="imu_hz"):
        SimParams(imu_hz=2000.0)


@pytest.mark.parametrize(("data", "named"), [
    ({"mass_kg": "x"}, "mass_kg: expected a number"),
    ({"mass_kg": 0}, "mass_kg must be > 0"),
    ({"max_thrust_n": -5.0}, "max_thrust_n must be > 0"),
    ({"drag_n_per_m_s": -1.0}, "drag_n_per_m_s must be >= 0"),
    ({"accel_noise_m_s2": (0.5, float("inf"), 1.4)}, "accel_noise_m_s2: expected a finite number"),
    ({"imu_hz": True}, "imu_hz: expected a number"),
    ({"home_alt_amsl_m": None}, "home_alt_amsl_m: expected a number"),
    ({"wind_ned_m_s": "abc"}, "wind_ned_m_s must be 3 numbers"),
    ({"wind_ned_m_s": [1, "x", 0]}, "wind_ned_m_s: expected a number"),
    ({"px4": {"COM_OF_LOSS_T": "x"}}, "PX4 parameter COM_OF_LOSS_T: expected a number"),
    ({"COM_OF_LOSS_T": float("nan")}, "PX4 parameter COM_OF_LOSS_T: expected a finite number"),
    ({"NAV_RCL_ACT": 2.5}, "PX4 parameter NAV_RCL_ACT is an integer"),
    ({"px4": [1]}, "must be a table"),
])
def test_bad_parameter_values_name_the_parameter(data, named):
    with pytest.raises(ValueError, match=named):
        SimParams.from_mapping(data)
