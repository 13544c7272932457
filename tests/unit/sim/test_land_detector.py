"""PX4's multicopter land detector as the sim runs it (services/sim/land_detector.py)."""

from __future__ import annotations

import math

from services.sim.land_detector import LandDetectorInput, MulticopterLandDetector
from services.sim.params import SimParams


def _step(d: MulticopterLandDetector, t_us: int, thrust: float, vz: float = 0.0, vz_sp: float = 0.7,
          rot: float = 0.0, climb: bool = True) -> bool:
    return d.update(LandDetectorInput(t_us=t_us, thrust_sp=thrust, hover_thrust=0.5, hover_estimate_valid=True,
                                      vz_ned_m_s=vz, vxy_m_s=0.0, vz_sp_ned_m_s=vz_sp, climb_rate_control=climb,
                                      rotation_rad_s=rot))


def test_landing_takes_the_three_stages_of_lndmc_trig_time_each_a_third():
    prm = dict(SimParams().px4)
    d = MulticopterLandDetector(prm)
    d.restart(0, landed=False)
    trig_us = prm["LNDMC_TRIG_TIME"] * 1e6
    t, landed_at = 0, None
    while t < 3 * trig_us and landed_at is None:  # on the ground, thrust at its minimum, descending commanded
        if _step(d, t, thrust=prm["MPC_THR_MIN"]):
            landed_at = t
        t += 4000
    assert landed_at is not None and abs(landed_at - trig_us) <= 3 * 4000 + 1, (landed_at, trig_us)


def test_no_commanded_descent_no_ground_contact_in_climb_rate_control():
    d = MulticopterLandDetector(dict(SimParams().px4))
    d.restart(0, landed=False)
    assert not any(_step(d, t, thrust=0.1, vz_sp=0.0) for t in range(0, 5_000_000, 4000))
    assert not d.ground_contact


def test_rotation_or_thrust_keeps_it_from_maybe_landed():
    prm = dict(SimParams().px4)
    d = MulticopterLandDetector(prm)
    d.restart(0, landed=False)
    rot = math.radians(prm["LNDMC_ROT_MAX"]) * 1.1
    assert not any(_step(d, t, thrust=prm["MPC_THR_MIN"], rot=rot) for t in range(0, 5_000_000, 4000))
    assert d.ground_contact and not d.maybe_landed


def test_a_climb_ends_landed_at_once():
    d = MulticopterLandDetector(dict(SimParams().px4))
    assert d.landed  # starts on the ground
    assert not _step(d, 0, thrust=0.7, vz=-1.0)  # thrust above the low-throttle limit, climbing
    assert not d.ground_contact and not d.maybe_landed
