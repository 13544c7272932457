"""Who flies (services/controller/pilot.py): our cascade on our estimate (:class:`AttitudePilot`)
or PX4's position controller on PX4's local position with PX4's LAND (:class:`PositionPilot`).
Directly on each pilot first, then whole flights of each through the sequencer against the
scripted PX4."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest

from schemas.enums import LandedState
from schemas.messages import LocalPosition, VehicleStatus
from services.controller.actions import SendPositionSetpoint, SendSetpoint
from services.controller.altitude import AltitudeController
from services.controller.horizontal import HorizontalGains, HorizontalHold
from services.controller.inputs import Inputs
from services.controller.mission import simple_mission
from services.controller.mission_runner import MissionRunner
from services.controller.outputs import Outputs
from services.controller.pacing import ImuGrid
from services.controller.phases import Phase
from services.controller.pilot import AttitudePilot, LandStep, Pilot, PositionPilot, make_pilot
from services.controller.sequencer_config import SequencerConfig
from services.controller.touchdown import TouchdownDetector
from tests.unit.controller.sequencer_rig import estimate_at, make, quick_mission


@dataclass
class Rig:
    pilot: Pilot
    inputs: Inputs
    out: Outputs
    runner: MissionRunner
    hold: HorizontalHold


def _rig(kind: str = "attitude", position_hold: bool = False) -> Rig:
    cfg = SequencerConfig(setpoint_kind=kind)
    mission = simple_mission(takeoff_m=2.0, hold_s=1.0, position_hold=position_hold)
    inputs = Inputs(cfg.estimate_timeout_s, cfg.status_timeout_s, cfg.heartbeat_period_s)
    out, runner, hold = Outputs(0.0), MissionRunner(mission, cfg.settle_s), HorizontalHold(HorizontalGains())
    td = TouchdownDetector(cfg.slow_height_m, cfg.still_vz_m_s, cfg.still_s, cfg.contact_thrust_margin,
                           cfg.touchdown_vz_m_s)
    pilot = make_pilot(cfg, mission, AltitudeController(None), hold, runner, inputs, out, td,
                       ImuGrid(cfg.max_setpoint_hz))
    return Rig(pilot, inputs, out, runner, hold)


def _feed(r: Rig, t: float, z: float = 0.0, vz: float = 0.0, lp_x: float | None = None) -> None:
    """Our estimate at height -z (NED), a fresh status in OFFBOARD and, given ``lp_x``, a local position."""
    t_us = round((30.0 + t) * 1e6)
    est = estimate_at(t_us, z=z)
    est.vz_ned_m_s = vz
    r.inputs.take_estimate(est, t)
    r.inputs.on_status(VehicleStatus(link_up=True, armed=True, nav_state_name="OFFBOARD",
                                     landed_state=LandedState.IN_AIR), t)
    if lp_x is not None:
        r.inputs.take_local_position(LocalPosition(t_us=t_us, x_ned_m=lp_x, y_ned_m=0.0, z_ned_m=z - 0.1,
                                                   vx_ned_m_s=0.0, vy_ned_m_s=0.0, vz_ned_m_s=vz), t, with_z=True)


def _started(kind: str, position_hold: bool = False) -> Rig:
    r = _rig(kind, position_hold)
    _feed(r, 0.0, z=0.0, lp_x=1.0)
    assert r.pilot.start() == ""
    r.runner.enter(0.0, 0, 0.0)  # the take-off to 2 m
    return r


def test_the_pilot_is_the_one_setpoint_kind_names():
    att, pos = _rig("attitude").pilot, _rig("position").pilot
    assert isinstance(att, AttitudePilot) and isinstance(pos, PositionPilot)
    assert (att.land_command, att.needs_local_z, att.rides_through_holes) == (None, False, True)
    assert (pos.land_command, pos.needs_local_z, pos.rides_through_holes) == ("land", True, False)


def test_each_pilot_measures_the_height_by_its_own_estimate():
    att, pos = _started("attitude"), _started("position")
    assert att.pilot.z_ground == 0.0 and pos.pilot.z_ground == pytest.approx(-0.1)  # PX4's local z
    _feed(att, 1.0, z=-1.5, lp_x=1.0)
    _feed(pos, 1.0, z=-1.5, lp_x=1.0)
    assert att.pilot.height_m() == pytest.approx(1.5) and pos.pilot.height_m() == pytest.approx(1.5)
    assert att.pilot.z_vz() == (-1.5, 0.0) and pos.pilot.z_vz() == (-1.6, 0.0)


def test_the_attitude_pilot_climbs_to_the_step_and_answers_the_estimate():
    r = _started("attitude")
    _feed(r, 0.004, z=0.0)
    actions: list = []
    assert r.pilot.fly(r.inputs.est, 0.004, 0.004, Phase.MISSION, actions)
    assert r.out.z_sp == -2.0 and r.out.vz_sp < 0 and r.out.thrust > 0.5  # up
    [sp] = actions
    assert isinstance(sp, SendSetpoint) and sp.sample_t_us == r.inputs.est.t_us and sp.thrust == r.out.thrust


def test_the_attitude_pilot_descends_at_the_landing_speeds():
    r = _started("attitude")
    for t, z, speed in ((0.004, -3.0, 0.7), (0.008, -1.0, 0.3)):  # above and below slow_height_m
        _feed(r, t, z=z)
        assert r.pilot.fly(r.inputs.est, 0.004, t, Phase.LAND, [])
        assert math.isnan(r.out.z_sp) and r.out.vz_sp == speed


def test_the_attitude_pilot_holds_x_y_only_on_a_fresh_local_position():
    r = _started("attitude", position_hold=True)
    _feed(r, 0.1, z=-1.0, lp_x=1.5)  # 0.5 m off where it armed
    assert not r.pilot.on_local_position(0.1, 0.1, Phase.MISSION, [])  # not a step of the phase table
    assert r.out.pitch_sp != 0.0
    r.pilot.fly(r.inputs.est, 0.004, 0.1, Phase.MISSION, [])
    assert r.out.pitch_sp != 0.0
    _feed(r, 1.0, z=-1.0)  # the local position is 0.9 s old: no hold
    r.pilot.fly(r.inputs.est, 0.004, 1.0, Phase.MISSION, [])
    assert r.out.roll_sp == r.out.pitch_sp == 0.0
    plain = _started("attitude", position_hold=False)
    _feed(plain, 0.1, z=-1.0, lp_x=1.5)
    plain.pilot.on_local_position(0.1, 0.1, Phase.MISSION, [])
    assert plain.out.roll_sp == plain.out.pitch_sp == 0.0


def _with_horizontal(r: Rig, x: float, y: float, valid: bool = True, ext=(0.0, 0.0), yaw: float = 0.0) -> None:
    """Our latest estimate gains a horizontal channel (ours: its own frame, not EKF2's)."""
    est = r.inputs.est
    est.x_ned_m, est.y_ned_m, est.vx_ned_m_s, est.vy_ned_m_s = x, y, 0.0, 0.0
    est.ext_accel_x_ned_m_s2, est.ext_accel_y_ned_m_s2 = ext
    est.yaw_rad = yaw
    est.horizontal.valid = valid


def test_the_attitude_pilot_holds_x_y_on_our_estimate_and_falls_back_to_px4s_declared():
    r = _rig("attitude", position_hold=True)
    _feed(r, 0.0, z=0.0, lp_x=1.0)
    _with_horizontal(r, 10.0, 20.0)  # our frame's origin is elsewhere than EKF2's
    assert r.pilot.start() == ""
    r.runner.enter(0.0, 0, 0.0)
    _feed(r, 0.1, z=-1.0, lp_x=1.0)  # EKF2 says: over the take-off point
    _with_horizontal(r, 9.5, 20.0)  # ours: 0.5 m south of it; ours flies
    r.pilot.fly(r.inputs.est, 0.004, 0.1, Phase.MISSION, [])
    assert r.pilot.horizontal_source == "estimate" and r.out.pitch_sp < 0.0  # nose down: north
    assert r.pilot.north_east_error_m(0.1) == pytest.approx((-0.5, 0.0))
    # a wind pushing north: fed forward, the tilt leans south against it at once
    _with_horizontal(r, 10.0, 20.0, ext=(1.0, 0.0))
    r.hold.reset()
    r.pilot.fly(r.inputs.est, 0.004, 0.1, Phase.MISSION, [])
    assert r.out.pitch_sp == pytest.approx(math.atan2(1.0, 9.80665), rel=1e-6)
    # our channel not valid (GPS lost beyond its bound): EKF2's local position, said so
    _feed(r, 0.2, z=-1.0, lp_x=1.4)
    _with_horizontal(r, 9.5, 20.0, valid=False)
    r.pilot.on_local_position(0.2, 0.1, Phase.MISSION, [])
    r.pilot.fly(r.inputs.est, 0.004, 0.2, Phase.MISSION, [])
    assert r.pilot.horizontal_source == "px4_local_position" and r.out.pitch_sp > 0.0  # 0.4 m north: back south
    # neither: level
    _feed(r, 1.5, z=-1.0)
    _with_horizontal(r, 9.5, 20.0, valid=False)
    r.pilot.fly(r.inputs.est, 0.004, 1.5, Phase.MISSION, [])
    assert r.pilot.horizontal_source == "" and r.out.roll_sp == r.out.pitch_sp == 0.0


def test_a_source_first_seen_in_flight_takes_the_point_where_the_vehicle_is():
    r = _started("attitude", position_hold=True)  # armed with no horizontal channel of ours
    _feed(r, 0.1, z=-1.0)
    _with_horizontal(r, 5.0, -3.0)
    r.pilot.fly(r.inputs.est, 0.004, 0.1, Phase.MISSION, [])
    assert r.pilot.horizontal_source == "estimate" and r.pilot.origins["estimate"] == (5.0, -3.0)
    assert r.pilot.north_east_error_m(0.1) == (0.0, 0.0)


def test_the_attitude_pilot_lands_on_ground_contact():
    r = _started("attitude")
    _feed(r, 1.0, z=-1.0, vz=0.3)
    assert r.pilot.land_step(1.0) == LandStep()  # descending, PX4 says in the air
    _feed(r, 1.1, z=0.0)
    r.inputs.on_status(VehicleStatus(link_up=True, armed=True, nav_state_name="OFFBOARD",
                                     landed_state=LandedState.ON_GROUND), 1.1)
    step = r.pilot.land_step(1.1)
    assert step.touchdown is not None and step.touchdown.how == "PX4 reports landed" and not step.command


def test_the_position_pilot_cannot_start_without_px4s_local_position():
    r = _rig("position")
    _feed(r, 0.0)
    assert r.pilot.start() == "PX4's local position is not valid: PX4's position controller cannot fly the mission"
    assert r.pilot.z_ground is None


def test_the_position_pilot_sends_the_steps_height_and_holds_x_y_where_it_armed():
    r = _started("position")
    _feed(r, 0.04, z=-0.5, lp_x=1.0)
    actions: list = []
    assert r.pilot.on_local_position(0.04, 0.04, Phase.MISSION, actions)  # a step of the phase table
    assert actions == [SendPositionSetpoint(1.0, 0.0, -0.1 - 2.0, 0.0)]
    _feed(r, 0.08, z=-0.7, lp_x=1.3)  # drifted: the setpoint stays where it armed
    actions = []
    r.pilot.on_local_position(0.08, 0.04, Phase.MISSION, actions)
    assert [(a.x_ned_m, a.y_ned_m) for a in actions] == [(1.0, 0.0)]
    assert math.isnan(r.out.thrust) and math.isnan(r.out.vz_sp) and r.out.setpoints_sent == 2
    assert not r.pilot.fly(r.inputs.est, 0.004, 0.08, Phase.MISSION, actions)  # no attitude setpoints
    assert len(actions) == 1


def test_the_position_pilot_sends_nothing_outside_the_mission_or_on_a_stale_estimate():
    r = _started("position")
    _feed(r, 0.04, z=-0.5, lp_x=1.0)
    actions: list = []
    r.pilot.on_local_position(0.04, 0.04, Phase.LAND, actions)
    assert actions == []
    r.inputs.take_local_position(LocalPosition(t_us=round(31.0e6), x_ned_m=1.0, y_ned_m=0.0, z_ned_m=-1.0,
                                               vx_ned_m_s=0.0, vy_ned_m_s=0.0, vz_ned_m_s=0.0), 1.0, with_z=True)
    r.pilot.on_local_position(1.0, 0.04, Phase.MISSION, actions)  # our estimate is 0.96 s old
    assert actions == []


def test_the_position_pilot_lands_by_px4s_land():
    r = _started("position")
    assert r.pilot.land_step(1.0) == LandStep(command="land")
    r.inputs.on_status(VehicleStatus(link_up=True, armed=True, nav_state_name="AUTO_LAND",
                                     landed_state=LandedState.IN_AIR), 1.0)
    assert r.pilot.land_step(1.0) == LandStep(watching="PX4 is landing (mode AUTO_LAND); waiting for it to disarm")
    r.inputs.on_status(VehicleStatus(link_up=True, armed=True, nav_state_name="AUTO_LAND",
                                     landed_state=LandedState.ON_GROUND), 2.0)
    assert r.pilot.land_step(2.0).on_ground


def test_px4s_position_controller_flies_the_mission_and_px4s_land_lands_it():
    px4 = make(mission=simple_mission(takeoff_m=2.0, hold_s=2.0, steps_m=[3.0], step_hold_s=1.0),
               setpoint_kind="position")
    peak = [0.0]
    px4.hooks.append((lambda p: peak.__setitem__(0, max(peak[0], -p.z)) and False, lambda p: None))
    px4.run(120.0)
    assert px4.seq.done and px4.seq.success, px4.reasons()
    assert px4.phase_path() == [Phase.WAIT_LINK, Phase.WAIT_ESTIMATE, Phase.STREAM, Phase.REQUEST_OFFBOARD, Phase.ARM,
                                Phase.MISSION, Phase.LAND, Phase.DONE]  # PX4 disarms by itself: no DISARM of ours
    assert [c[1] for c in px4.commands] == ["set_mode", "arm", "land"]
    assert peak[0] == pytest.approx(3.0, abs=0.3)
    t_mission, t_land = px4.phase_entries(Phase.MISSION)[0], px4.phase_entries(Phase.LAND)[0]
    assert px4.position_setpoints and all(t_mission <= t <= t_land for t, _ in px4.position_setpoints)
    assert not [t for t, _ in px4.setpoints if t_mission < t]  # no attitude setpoints in flight
    assert {round(sp.z_ned_m, 6) for _, sp in px4.position_setpoints} == {-2.0, -3.0}
    assert "landing: PX4's LAND mode lands the vehicle" in px4.reasons()
    assert px4.seq.result().flight_time_s is not None
    assert px4.seq.status_message().setpoint_kind == "position"


def test_px4s_position_controller_rides_no_estimate_hole():
    # PX4 flies on its own estimate: a hole in ours (short of stale) sends no level attitude setpoints
    # (they would take the vehicle from PX4's position controller); the position setpoints go on
    px4 = make(mission=quick_mission(hold_s=4.0), setpoint_kind="position")
    px4.run(60.0, until=lambda p: p.seq.phase is Phase.MISSION and -p.z > 1.5)
    t_hole, n = px4.t, len(px4.position_setpoints)
    px4.estimator_alive = False
    px4.run(0.3, until=lambda p: False)
    assert not [t for t, _ in px4.setpoints if t > t_hole] and px4.seq.ride_throughs == 0
    assert len(px4.position_setpoints) >= n + 5  # on PX4's local position (25 Hz here)
    px4.estimator_alive = True
    px4.run(80.0)
    assert px4.seq.success, px4.reasons()


def test_px4s_position_controller_without_a_local_position_never_takes_off():
    px4 = make(setpoint_kind="position")
    plain = px4.seq.on_local_position
    px4.seq.on_local_position = lambda lp, now: plain(LocalPosition(t_us=lp.t_us, x_ned_m=0.0, y_ned_m=0.0,
                                                                    z_ned_m=math.nan, vx_ned_m_s=0.0,
                                                                    vy_ned_m_s=0.0, vz_ned_m_s=0.0), now)
    px4.run(60.0)
    assert px4.seq.phase is Phase.ABORTED
    assert px4.seq.reason == "PX4's local position is not valid: PX4's position controller cannot fly the mission"
    assert not px4.position_setpoints and "land" not in [c[1] for c in px4.commands]


def test_setpoints_always_finite_unit_quaternion_and_within_thrust_limits():
    px4 = make(mission=simple_mission(takeoff_m=3.0, hold_s=2.0, steps_m=[1.0, 4.0], step_hold_s=1.0,
                                      position_hold=True))
    px4.run(120.0)
    assert px4.seq.success, px4.reasons()
    assert len(px4.setpoints) > 1000
    for _, sp in px4.setpoints:
        assert math.isfinite(sp.thrust) and 0.0 <= sp.thrust <= 0.8
        assert math.fsum(q * q for q in sp.q_wxyz) == pytest.approx(1.0)
