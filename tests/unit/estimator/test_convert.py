"""The schema -> filter feeders of ``services/estimator/convert.py`` (pure): the commanded thrust on
PX4's clock (the setpoint's own ``sample_t_us``, else its host time through ``Px4Clock``), GPS
course/speed to north/east velocity (zero at rest), PX4's status to armed / on the ground.

``Inputs`` is a filter (an ``EkfBase``) that records the default model's extra inputs, so the
exact arguments the feeders pass can be checked; the same messages are also fed to a real
``DefaultEkf`` and its response checked."""

from __future__ import annotations

import math

import pytest

from schemas.messages import AttitudeSetpoint, GpsSample, ImuSample, Px4Attitude, VehicleStatus
from services.estimator.convert import feed_attitude, feed_clock, feed_gps, feed_imu, feed_setpoint, feed_status
from services.estimator.ekf import EkfBase, make_ekf
from services.estimator.models import OK
from services.px4 import mavlink as mav
from services.px4.clock import Px4Clock

G = 9.80665


DT = 0.004


LEVEL = (1.0, 0.0, 0.0, 0.0)


class Inputs(EkfBase):
    model = "seed"

    def __init__(self) -> None:
        super().__init__()
        self.calls: list[tuple] = []

    def thrust(self, t_us, thrust):
        self.calls.append(("thrust", t_us, thrust))

    def heading(self, yaw_rad):
        self.calls.append(("heading", yaw_rad))

    def vehicle_state(self, armed, on_ground):
        self.calls.append(("vehicle_state", armed, on_ground))

    def gps(self, t_us, alt_msl_m, vn_m_s, ve_m_s):
        self.calls.append(("gps", t_us, alt_msl_m, vn_m_s, ve_m_s))
        return OK


def imu(t_us: int, rx_us: int = 0) -> ImuSample:
    return ImuSample(t_us=t_us, accel_m_s2=(0.0, 0.0, -G), gyro_rad_s=(0.0, 0.0, 0.0), accel_dt_s=DT, gyro_dt_s=DT,
                     rx_us=rx_us)


def gps(speed: float, course: float, alt: float = 489.4, t_us: int = 1_000) -> GpsSample:
    return GpsSample(t_us=t_us, fix_type=3, lat_deg=47.4, lon_deg=8.5, alt_msl_m=alt, ground_speed_m_s=speed,
                     course_rad=course)


def test_px4_clock_maps_host_time_through_the_newest_imu_sample():
    c = Px4Clock()
    assert c.now_us(5_000_000) == 0  # no IMU sample yet
    feed_clock(c, imu(1_000_000, rx_us=0))  # a sample without a receive time does not map
    assert c.now_us(5_000_000) == 0
    feed_clock(c, imu(1_000_000, rx_us=1_700_000_000_000_000))
    assert c.now_us(1_700_000_000_020_000) == 1_020_000  # 20 ms after PX4's sample
    assert c.now_us(1_699_999_999_990_000) == 1_000_000  # before it: never earlier than the sample
    feed_clock(c, imu(1_004_000, rx_us=1_700_000_000_010_000))  # the newest pair wins
    assert c.now_us(1_700_000_000_020_000) == 1_014_000


def test_feed_setpoint_uses_the_imu_sample_it_answers():
    e = Inputs()
    c = Px4Clock()
    feed_clock(c, imu(2_000_000, rx_us=1_700_000_000_000_000))
    feed_setpoint(e, AttitudeSetpoint(t_us=1_700_000_000_500_000, q_wxyz=LEVEL, thrust=0.55, sample_t_us=1_234_000),
                  c)
    assert e.calls == [("thrust", 1_234_000, 0.55)]  # its sample_t_us, not the mapped host time


def test_feed_setpoint_idle_stream_maps_its_host_time():
    e = Inputs()
    c = Px4Clock()
    sp = AttitudeSetpoint(t_us=1_700_000_000_030_000, q_wxyz=LEVEL, thrust_body=(0.0, 0.0, -0.4))
    feed_setpoint(e, sp, c)
    assert e.calls == []  # no IMU sample yet: no PX4 time for it
    feed_clock(c, imu(2_000_000, rx_us=1_700_000_000_000_000))
    feed_setpoint(e, sp, c)
    assert e.calls == [("thrust", 2_030_000, 0.4)]  # thrust_body[2] = -thrust


def test_feed_setpoint_without_a_thrust_is_ignored():
    e = Inputs()
    feed_setpoint(e, AttitudeSetpoint(t_us=1, q_wxyz=LEVEL, sample_t_us=5_000), Px4Clock())
    assert e.calls == []


def test_fed_setpoints_drive_the_default_models_lagged_thrust():
    e = make_ekf("default")
    c = Px4Clock()
    t = 0
    for k in range(100):
        t += 4000
        m = imu(t, rx_us=1_700_000_000_000_000 + t)
        feed_clock(c, m)
        feed_setpoint(e, AttitudeSetpoint(t_us=1_700_000_000_000_000 + t, q_wxyz=LEVEL, thrust=0.6,
                                          sample_t_us=t if k % 2 else 0), c)  # both ways of placing it
        if k % 5 == 0:
            e.altimeter(t, 0.0)
        feed_imu(e, m)
    assert e.vert.thrust_lag == pytest.approx(0.6, abs=5e-3)  # the motors' lag caught up with the command


@pytest.mark.parametrize(("speed", "course", "vn", "ve"), [
    (0.0, float("nan"), 0.0, 0.0),  # at rest the course is meaningless (PX4 reports none): zero velocity
    (0.004, 1.0, 0.0, 0.0),
    (2.0, 0.0, 2.0, 0.0),  # north
    (2.0, math.pi / 2, 0.0, 2.0),  # east
    (3.0, math.radians(225.0), -3.0 / math.sqrt(2), -3.0 / math.sqrt(2)),  # south-west
])
def test_feed_gps_velocity_from_speed_and_course(speed, course, vn, ve):
    e = Inputs()
    assert feed_gps(e, gps(speed, course, t_us=7_000)) == OK
    (name, t_us, alt, got_vn, got_ve), = e.calls
    assert (name, t_us, alt) == ("gps", 7_000, 489.4)
    assert got_vn == pytest.approx(vn, abs=1e-12) and got_ve == pytest.approx(ve, abs=1e-12)


@pytest.mark.parametrize(("speed", "course"), [(2.0, float("nan")), (float("nan"), 1.0)])
def test_feed_gps_unknown_velocity_is_nan(speed, course):
    e = Inputs()
    feed_gps(e, gps(speed, course))
    (_, _, alt, vn, ve), = e.calls
    assert alt == 489.4 and math.isnan(vn) and math.isnan(ve)


def test_feed_gps_at_rest_holds_the_default_models_body_velocity_at_zero():
    e = make_ekf("default")
    t = 0
    for k in range(250):
        t += 4000
        if k % 5 == 0:
            e.altimeter(t, 0.0)
        e.imu(t, 0.0, 0.0, -G, 0.0, 0.0, 0.0, DT, DT)
        if k % 25 == 24:
            feed_attitude(e, Px4Attitude(t_us=t, q_wxyz=LEVEL, roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.7,
                                         rollspeed_rad_s=0.0, pitchspeed_rad_s=0.0, yawspeed_rad_s=0.0))
            feed_gps(e, gps(0.0, float("nan"), t_us=t))
    assert e.heading_rad == 0.7
    assert e.gps_vel_updates == 10 and e.gps_vel_gated == 0
    assert e.vert.gps_updates == 9  # the first fix initialised the GPS altitude offset
    P = e.covariance_matrix()
    assert P[8][8] < 0.01 and P[9][9] < 0.01  # the body velocity is known now (0.5 m/s initially)


@pytest.mark.parametrize(("landed", "on_ground"), [
    (mav.MAV_LANDED_STATE_UNDEFINED, None),
    (mav.MAV_LANDED_STATE_ON_GROUND, True),
    (mav.MAV_LANDED_STATE_IN_AIR, False),
    (mav.MAV_LANDED_STATE_TAKEOFF, False),
    (mav.MAV_LANDED_STATE_LANDING, False),
])
@pytest.mark.parametrize("armed", [False, True])
def test_feed_status(armed, landed, on_ground):
    e = Inputs()
    feed_status(e, VehicleStatus(t_us=1, link_up=True, armed=armed, landed_state=landed))
    assert e.calls == [("vehicle_state", armed, on_ground)]


def test_feed_status_without_the_link_is_ignored():
    e = Inputs()
    feed_status(e, VehicleStatus(t_us=1, link_up=False, armed=True, landed_state=mav.MAV_LANDED_STATE_IN_AIR))
    assert e.calls == []


def test_fed_status_sets_the_default_models_ground_state():
    e = make_ekf("default")
    feed_status(e, VehicleStatus(t_us=1, link_up=True, armed=False, landed_state=mav.MAV_LANDED_STATE_ON_GROUND))
    assert e.vert.ground_lock and e.vert.at_rest
    # no link: no news
    feed_status(e, VehicleStatus(t_us=2, link_up=False, armed=True, landed_state=mav.MAV_LANDED_STATE_IN_AIR))
    assert e.vert.ground_lock and e.vert.at_rest
    feed_status(e, VehicleStatus(t_us=3, link_up=True, armed=True, landed_state=mav.MAV_LANDED_STATE_IN_AIR))
    assert not e.vert.ground_lock and not e.vert.at_rest


@pytest.mark.parametrize("course", [math.inf, -math.inf, math.nan])
def test_a_course_that_is_not_finite_is_an_unknown_velocity_never_a_raise(course):
    # an infinite course once raised "math domain error" in the estimator (tests/flight/test_fuzz.py)
    from services.estimator.convert import gps_velocity_ne

    m = GpsSample(t_us=1, fix_type=3, lat_deg=47.0, lon_deg=8.0, alt_msl_m=480.0, ground_speed_m_s=2.0,
                  course_rad=course)
    vn, ve = gps_velocity_ne(m)
    assert math.isnan(vn) and math.isnan(ve)
    e = make_ekf("default")
    feed_gps(e, m)  # counted by the filters, never raised
    at_rest = GpsSample(t_us=2, fix_type=3, lat_deg=47.0, lon_deg=8.0, alt_msl_m=480.0, ground_speed_m_s=0.0,
                        course_rad=course)
    assert gps_velocity_ne(at_rest) == (0.0, 0.0)  # at rest the course does not matter
