"""The flight analysis on synthetic flights whose answers are known."""

from __future__ import annotations

import math

import numpy as np
import pytest

from schemas.messages import AttitudeSetpoint, ControllerStatus, EstimatorState, GroundTruth, VehicleStatus
from services.cli.sitl.analysis import Flight, analyse, estimator_rmse, step_response

S = 1_000_000  # µs per second


def _truth(t_s: float, alt: float, vz_up: float = 0.0, on_ground: bool = False, roll: float = 0.0) -> GroundTruth:
    us = int(t_s * S)
    return GroundTruth(t_us=us, pub_us=us, position_ned_m=(0.0, 0.0, -alt), velocity_ned_m_s=(0.0, 0.0, -vz_up),
                       q_wxyz=(1.0, 0.0, 0.0, 0.0), roll_rad=roll, pitch_rad=0.0, yaw_rad=0.0,
                       angular_velocity_frd_rad_s=(0.0, 0.0, 0.0), specific_force_frd_m_s2=(0.0, 0.0, -9.81),
                       motor_thrust_n=(0.0,) * 4, on_ground=on_ground)


def _ctrl(t_s: float, phase: str, alt_sp: float, step: str) -> ControllerStatus:
    return ControllerStatus(pub_us=int(t_s * S), phase=phase, z_setpoint_ned_m=-alt_sp, mission_step_name=step)


def _flight(hover_noise_m: float, touchdown_v: float) -> Flight:
    rng = np.random.default_rng(0)
    f = Flight()
    f.setpoints.append(AttitudeSetpoint(pub_us=0, q_wxyz=(1.0, 0.0, 0.0, 0.0), thrust=0.1))
    f.vehicle.append(VehicleStatus(pub_us=int(0.5 * S), link_up=True, nav_state_name="OFFBOARD", armed=False))
    f.vehicle.append(VehicleStatus(pub_us=int(1.5 * S), link_up=True, nav_state_name="OFFBOARD", armed=True,
                                   landed_state=2))
    for i in range(0, 600):  # 60 s at 10 Hz
        t = i / 10
        if t < 10:
            f.controller.append(_ctrl(t, "MISSION", 2.0, "takeoff"))
        elif t < 40:
            f.controller.append(_ctrl(t, "MISSION", 5.0, "hover"))
        else:
            f.controller.append(_ctrl(t, "LAND", float("nan"), ""))
    for i in range(0, 6000):  # 100 Hz truth
        t = i / 100
        if t < 2:
            alt = 0.0
        elif t < 10:
            alt = 2.0
        elif t < 40:
            alt = 5.0 + (3.0 * math.exp(-(t - 10) * 2) * -1 if t < 12 else 0.0) + rng.normal(0, hover_noise_m)
        elif t < 45:
            alt = max(0.0, 5.0 - (t - 40))
        else:
            alt = 0.0
        on_ground = t < 2 or t >= 45
        vz = touchdown_v if 44 <= t < 45 else 0.0
        f.truth.append(_truth(t, alt, vz_up=-vz, on_ground=on_ground))
    f.vehicle.append(VehicleStatus(pub_us=int(59 * S), link_up=True, nav_state_name="AUTO_LOITER", armed=False,
                                   landed_state=1))
    return f


def test_step_response_of_a_known_second_order_curve():
    t = np.linspace(0, 10, 10001)
    wn, zeta = 2.0, 0.6
    wd = wn * math.sqrt(1 - zeta**2)
    y = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t))
    alt = 2.0 + 3.0 * y
    overshoot, settling = step_response(t * S, alt, 0.0, 2.0, 5.0, 10 * S, 0.02)
    assert overshoot == pytest.approx(100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2)), rel=1e-3)
    # 2% settling of this curve (computed by brute force on the same samples).
    outside = np.abs(alt - 5.0) > 0.06
    assert settling == pytest.approx(t[np.nonzero(outside)[0][-1] + 1], abs=1e-3)


def test_step_that_never_settles_is_infinite():
    t = np.linspace(0, 5, 501) * S
    alt = np.full_like(t, 4.0)
    assert step_response(t, alt, 0.0, 2.0, 5.0, 5 * S, 0.02)[1] == math.inf


def test_a_good_flight_passes_its_checks():
    s = analyse(_flight(hover_noise_m=0.01, touchdown_v=0.3))
    assert s["reached_offboard"] and s["landed_disarmed"]
    assert s["time_to_offboard_s"] == pytest.approx(1.5)
    assert s["hover_rms_m"] == pytest.approx(0.01, rel=0.15)
    assert s["hover_window_s"] == pytest.approx(20.0, abs=0.2)
    assert s["step_from_m"] == 2.0 and s["step_to_m"] == 5.0
    assert s["step_overshoot_pct"] < 5.0
    assert s["touchdown_speed_m_s"] == pytest.approx(0.3)
    assert s["checks"]["hover_rms"] and s["checks"]["touchdown_speed"]


def test_a_noisy_hover_and_hard_landing_fail():
    s = analyse(_flight(hover_noise_m=0.2, touchdown_v=1.2))
    assert not s["checks"]["hover_rms"]
    assert not s["checks"]["touchdown_speed"]
    assert not s["passed"]


def test_a_flight_that_never_reached_offboard_fails_cleanly():
    s = analyse(Flight())
    assert s["reached_offboard"] is False and s["passed"] is False
    assert s["hover_rms_m"] is None and s["time_to_offboard_s"] is None


def test_estimator_rmse_against_interpolated_truth():
    truth = [_truth(t / 100, 3.0 + t / 100, roll=0.01) for t in range(0, 1000)]
    est = [EstimatorState(t_us=int(t * 0.004 * S), model="default", roll_rad=0.01 + 0.001, pitch_rad=0.0,
                          yaw_rate_rad_s=0.0, z_ned_m=-(3.0 + t * 0.004) + 0.02, vz_ned_m_s=0.0)
           for t in range(1, 2000)]
    r = estimator_rmse(truth, est)
    assert r["z_m"] == pytest.approx(0.02, abs=1e-6)  # µs rounding of t_us
    assert r["roll_deg"] == pytest.approx(math.degrees(0.001), rel=1e-6)
    assert r["samples"] == len(est)  # all inside the truth span, all airborne


def test_px4_estimate_stands_in_for_truth_on_real_px4():
    from schemas.messages import LocalPosition, Px4Attitude
    from services.cli.sitl.report import px4_as_reference

    local = []
    for i in range(500):  # boots at z=0.1 (NED), climbs to 2 m, descends at 0.4 m/s, rests
        t = i / 50
        z = 0.1 if t < 1 else max(-1.9, 0.1 - (t - 1) * 2) if t < 3 else min(0.1, -1.9 + (t - 3) * 0.4)
        vz = 0.0 if z >= 0.1 else 0.4 if t >= 3 else -2.0
        local.append(LocalPosition(t_us=int(t * S), pub_us=int(t * S), x_ned_m=0.0, y_ned_m=0.0, z_ned_m=z,
                                   vx_ned_m_s=0.0, vy_ned_m_s=0.0, vz_ned_m_s=vz))
    att = [Px4Attitude(t_us=0, q_wxyz=(1.0, 0.0, 0.0, 0.0), roll_rad=0.01, pitch_rad=0.0, yaw_rad=0.0,
                       rollspeed_rad_s=0.0, pitchspeed_rad_s=0.0, yawspeed_rad_s=0.0)]
    ref = px4_as_reference(local, att)
    assert len(ref) == len(local) and ref[0].on_ground and not ref[100].on_ground and ref[-1].on_ground
    assert ref[5].roll_rad == 0.01
    s = analyse(Flight(truth=ref))
    assert s["touchdown_speed_m_s"] == pytest.approx(0.4)


def test_time_to_offboard_prefers_the_autopilots_own_state():
    f = _flight(hover_noise_m=0.01, touchdown_v=0.3)
    for g in f.truth:
        if g.pub_us >= int(1.2 * S):
            g.armed, g.nav_state_name = True, "OFFBOARD"
    s = analyse(f)
    assert s["time_to_offboard_s"] == pytest.approx(1.2)
    assert s["time_to_offboard_status_s"] == pytest.approx(1.5)  # the heartbeat showed it later
    assert s["time_to_offboard_source"].startswith("autopilot state")


def test_step_is_judged_through_the_hold_that_follows_it():
    """The altitude step's own segment may end before the truth settles (the controller moves
    on when its estimate is close): overshoot and settling are judged until the setpoint moves."""
    f = Flight()
    for i in range(400):
        t = i / 10
        step, alt_sp = ("takeoff", 2.0) if t < 10 else ("altitude 5 m", 5.0) if t < 11 else ("hold 29 s", 5.0)
        if 10 <= t < 10.1:
            alt_sp = 2.0  # the step's first status still carries the old setpoint
        f.controller.append(_ctrl(t, "MISSION", alt_sp, step))
    for i in range(4000):
        t = i / 100
        alt = 2.0 if t < 10 else 5.0 + 0.3 * math.exp(-(t - 12) ** 2 * 4) if t < 20 else 5.0  # bump at 12 s
        f.truth.append(_truth(t, alt))
    s = analyse(f)
    assert s["step_from_m"] == 2.0 and s["step_to_m"] == 5.0
    assert s["step_overshoot_pct"] == pytest.approx(10.0, rel=0.02)  # 0.3 m of a 3 m step, after 11 s
    assert s["settling_s"] > 2.0  # the bump at 12 s counts; measured from the step's start at 10 s


def test_every_step_is_judged_and_the_worst_one_counts():
    """Two steps, 2 m -> 5 m (clean) then 5 m -> 3 m (overshooting 20 %, never settling in the
    band): each is reported, and the checks take the worst, not the first."""
    f = Flight()
    for i in range(0, 400):  # 40 s of statuses at 10 Hz
        t = i / 10
        alt_sp, name = (2.0, "takeoff") if t < 10 else (5.0, "up") if t < 20 else (3.0, "down")
        f.controller.append(_ctrl(t, "MISSION", alt_sp, name))
    for i in range(0, 4000):
        t = i / 100
        if t < 10:
            alt = 2.0
        elif t < 20:
            alt = 5.0 - 3.0 * math.exp(-(t - 10) * 3)
        else:  # undershoots to 2.6 m and oscillates slowly about 3 m by +-0.2 m (outside the 2 % band)
            alt = 3.0 - 0.4 * math.exp(-(t - 20) * 0.05) * math.sin(min((t - 20) * 2, math.pi / 2) + (t - 20) * 0.3)
        f.truth.append(_truth(t, alt))
    s = analyse(f)
    assert [(st["from_m"], st["to_m"]) for st in s["steps"]] == [(2.0, 5.0), (5.0, 3.0)]
    first, second = s["steps"]
    assert first["overshoot_pct"] < 1.0 and first["settling_s"] < 2.0
    assert second["overshoot_pct"] > 10.0 and second["settling_s"] == math.inf
    assert s["step_overshoot_pct"] == second["overshoot_pct"] and s["settling_s"] == math.inf
    assert s["step_from_m"] == 2.0 and s["step_to_m"] == 5.0  # the first step's, beside the worst numbers
    assert not s["checks"]["step_overshoot"] and not s["checks"]["settling"]


def test_settling_is_the_transient_not_a_later_hover_wobble():
    """Settled once inside the band for the dwell (2 s): a hover excursion 10 s later is hover
    quality (the hover RMS judges it), not an unsettled step; a response that leaves the band again
    before the dwell is not settled yet."""
    t = np.linspace(0, 20, 2001)
    alt = 5.0 - 3.0 * np.exp(-t * 2.0)  # 2 m -> 5 m, inside the 6 cm band from ~1.96 s
    alt[(t > 12.0) & (t < 12.3)] = 4.9  # a wobble out of the band during the hold
    _, settling = step_response(t * S, alt, 0.0, 2.0, 5.0, 20 * S, 0.02)
    entered = t[np.nonzero(np.abs(alt - 5.0) <= 0.06)[0][0]]
    assert settling == pytest.approx(entered, abs=1e-6) and 1.9 < settling < 2.0
    alt2 = alt.copy()
    alt2[(t > 2.5) & (t < 2.8)] = 4.9  # out again 0.55 s after entering: the transient was not over
    assert step_response(t * S, alt2, 0.0, 2.0, 5.0, 20 * S, 0.02)[1] == pytest.approx(2.8, abs=0.011)


def _xy_flight(offset_east_m: float, goto_north_m: float | None) -> Flight:
    """Take off at (1, 2) (truth frame), hold 30 s a point ``offset_east_m`` east of the commanded
    one circling 0.1 m about it; optionally a goto north at 40 s that arrives with a 10 % overshoot."""
    f = Flight()
    for i in range(0, 7000):  # 70 s at 100 Hz
        t = i / 100
        north = 0.1 * math.cos(t)
        east = offset_east_m + 0.1 * math.sin(t)
        if goto_north_m is not None and t >= 40:
            s = min(1.0, (t - 40) / 4)
            bump = 0.1 * math.sin(math.pi * min(1.0, max(0.0, (t - 44) / 2)))  # past the point, and back
            north += goto_north_m * (s + bump)
        us = int(t * S)
        on_ground = t < 2
        f.truth.append(GroundTruth(
            t_us=us, pub_us=us, position_ned_m=(1.0 + (0 if on_ground else north), 2.0 + (0 if on_ground else east),
                                                0.0 if on_ground else -5.0),
            velocity_ned_m_s=(-0.1 * math.sin(t), 0.1 * math.cos(t), 0.0), q_wxyz=(1.0, 0.0, 0.0, 0.0), roll_rad=0.0,
            pitch_rad=0.0, yaw_rad=0.0, angular_velocity_frd_rad_s=(0.0, 0.0, 0.0),
            specific_force_frd_m_s2=(0.0, 0.0, -9.81), motor_thrust_n=(0.0,) * 4, on_ground=on_ground))
    for i in range(0, 700):
        t = i / 10
        north_sp = goto_north_m if goto_north_m is not None and t >= 40 else 0.0
        f.controller.append(ControllerStatus(pub_us=int(t * S), phase="MISSION", z_setpoint_ned_m=-5.0,
                                             mission_step_name="goto" if t >= 40 else "hold",
                                             north_setpoint_m=north_sp, east_setpoint_m=0.0,
                                             horizontal_source="estimate"))
    return f


def test_the_horizontal_hold_is_judged_about_the_commanded_point_and_about_its_mean():
    s = analyse(_xy_flight(offset_east_m=0.3, goto_north_m=None))
    assert s["horizontal_commanded"]
    # 0.3 m east of the point, circling 0.1 m about its own mean at 0.1 m/s
    assert s["horizontal_rms_about_mean_m"] == pytest.approx(0.1, abs=0.005)
    assert s["horizontal_rms_m"] == pytest.approx(math.sqrt(0.3**2 + 0.1**2), abs=0.01)
    assert s["horizontal_speed_rms_m_s"] == pytest.approx(0.1, abs=1e-3)
    assert s["horizontal_mean_offset_m"][1] == pytest.approx(0.3, abs=0.01)
    assert s["horizontal_sources"] == {"estimate": 700}
    assert not s["checks"]["horizontal_rms"]  # 0.32 m > 0.25 m
    assert analyse(_xy_flight(offset_east_m=0.0, goto_north_m=None))["checks"]["horizontal_rms"]


def test_a_goto_is_judged_per_axis_like_an_altitude_step():
    s = analyse(_xy_flight(offset_east_m=0.0, goto_north_m=3.0))
    (step,) = s["xy_steps"]  # east did not move: only north is a step
    assert step["axis"] == "north" and step["from_m"] == 0.0 and step["to_m"] == 3.0
    assert s["xy_step_overshoot_pct"] == pytest.approx(step["overshoot_pct"])
    assert 5.0 < step["overshoot_pct"] < 20.0  # 10 % of the move plus the 0.1 m circle
    assert "xy_step_overshoot" in s["checks"] and "xy_settling" in s["checks"]


def test_a_mission_without_an_altitude_step_has_no_step_checks():
    """One long hover (the soak's mission): nothing to judge a step on, so no step check fails it."""
    f = Flight()
    for i in range(0, 300):
        f.controller.append(_ctrl(i / 10, "MISSION", 3.0, "hold"))
    for i in range(0, 3000):
        f.truth.append(_truth(i / 100, 3.0))
    s = analyse(f)
    assert s["steps"] == [] and s["step_overshoot_pct"] is None
    assert "step_overshoot" not in s["checks"] and "settling" not in s["checks"]
    assert s["checks"]["hover_rms"]
