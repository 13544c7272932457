"""flightstack sitl's vehicle and wind: --airframe pairs checked by the sim's own parameter rules,
the SIH names they map to, the true vehicle the report shows, the sim's parameter file, --wind."""

from __future__ import annotations

import math

import pytest

from services.cli.sitl.app import _airframe, _sim_params_file, main, vehicle_truth
from services.controller.mission import MissionError, parse_wind_flag
from services.px4.sitl import SIH_AIRFRAME_PARAMS
from services.runtime import ConfigError
from services.sim.params import SimParams


def test_airframe_pairs_are_sim_parameters_with_a_sih_name():
    assert _airframe(["mass_kg=1.4", "max_thrust_n=8"]) == {"mass_kg": 1.4, "max_thrust_n": 8.0}
    assert set(SIH_AIRFRAME_PARAMS) <= set(SimParams.__dataclass_fields__)
    for bad, message in (("mass=1.4", "KEY one of"), ("mass_kg=heavy", "not a number"),
                         ("mass_kg=-1", "mass_kg"), ("mass_kg", "KEY=VALUE")):
        with pytest.raises(ConfigError) as exc:
            _airframe([bad])
        assert message in str(exc.value)


def test_the_true_vehicle_is_the_sims_with_the_airframe():
    v = vehicle_truth({"mass_kg": 1.4})
    assert v["hover_thrust"] == pytest.approx(1.4 * 9.80665 / 20.0)
    assert v["thrust_to_weight"] == pytest.approx(20.0 / (1.4 * 9.80665))
    assert vehicle_truth({})["hover_thrust"] == pytest.approx(SimParams().hover_thrust())


def test_wind_flag_and_the_sim_parameter_file(tmp_path):
    w = parse_wind_flag("5@270,gust=1,tau=3")
    assert (w.speed_m_s, w.from_deg, w.gust_rms_m_s, w.gust_tau_s) == (5.0, 270.0, 1.0, 3.0)
    path = _sim_params_file(tmp_path, {"mass_kg": 1.4}, w)
    p = SimParams.from_file(path)
    assert p.mass_kg == 1.4 and p.gust_std_m_s == 1.0 and p.gust_tau_s == 3.0
    assert p.wind_ned_m_s[1] == pytest.approx(5.0) and abs(p.wind_ned_m_s[0]) < 1e-9  # from the west: east
    assert _sim_params_file(tmp_path / "none", {}, None) is None
    for bad in ("fast", "5@west", "5,gusts=1", "50"):
        with pytest.raises(MissionError):
            parse_wind_flag(bad)
    assert math.isclose(parse_wind_flag("3").ned_m_s()[0], -3.0)  # from the north: the air goes south


def test_bad_vehicle_or_wind_flags_exit_2_before_anything_starts(tmp_path, capsys):
    assert main(["--output", str(tmp_path / "f"), "--airframe", "mass_kg=0"]) == 2
    assert "--airframe" in capsys.readouterr().err
    assert main(["--output", str(tmp_path / "f"), "--wind", "5@nowhere"]) == 2
    assert "--wind" in capsys.readouterr().err
    assert main(["--output", str(tmp_path / "f"), "--mission", "no-such-mission"]) == 2
    assert "shipped missions" in capsys.readouterr().err
    assert not (tmp_path / "f").exists()
