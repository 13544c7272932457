"""Missions: files (TOML, YAML), the CLI flags, validation errors that name the problem."""

from __future__ import annotations

import math

import pytest

from harness.processes import ROOT
from services.controller.altitude import AltitudeGains
from services.controller.config import build_parser, config_from_args, load_parameters
from services.controller.mission import (
    MissionError,
    Step,
    load_mission,
    mission_from_dict,
    shipped_missions,
    simple_mission,
)
from services.controller.sequencer_config import SequencerConfig
from services.runtime import ConfigError

MISSIONS = ROOT / "services" / "controller" / "missions"


def test_example_missions_load():
    files = sorted(MISSIONS.glob("*.toml")) + sorted(MISSIONS.glob("*.yaml"))
    assert len(files) >= 3
    for f in files:
        m = load_mission(f)
        assert m.steps[0].kind == "takeoff" and m.steps[-1].kind == "land"


def test_toml_short_and_long_forms(tmp_path):
    f = tmp_path / "m.toml"
    f.write_text('name = "t"\nposition_hold = true\n[[steps]]\ntakeoff = 3\n[[steps]]\nhold = 2.5\n'
                 '[[steps]]\ntype = "altitude"\naltitude_m = 6\ntimeout_s = 30\ntolerance_m = 0.2\n')
    m = load_mission(f)
    assert m.name == "t" and m.position_hold
    assert m.steps == (Step("takeoff", altitude_m=3.0), Step("hold", duration_s=2.5),
                       Step("altitude", altitude_m=6.0, timeout_s=30.0, tolerance_m=0.2), Step("land"))
    assert m.describe() == "takeoff 3 m -> hold 2.5 s -> altitude 6 m -> land"


def test_yaml_file(tmp_path):
    f = tmp_path / "m.yaml"
    f.write_text("steps:\n  - takeoff: 2\n  - hold: 1\n  - land: true\n")
    m = load_mission(f)
    assert [s.kind for s in m.steps] == ["takeoff", "hold", "land"]


@pytest.mark.parametrize(
    ("doc", "message"),
    [
        ({"steps": []}, "no steps"),
        ({"steps": [{"hold": 1}]}, "step 1 must be a takeoff"),
        ({"steps": [{"takeoff": 2}, {"takeoff": 3}]}, "step 2: only the first step can be a takeoff"),
        ({"steps": [{"takeoff": 2}, {"land": True}, {"hold": 1}]}, "step 2: land must be the last step"),
        ({"steps": [{"takeoff": 500}]}, "step 1 (takeoff) altitude: 500 is outside"),
        ({"steps": [{"takeoff": "high"}]}, "expected a number"),
        ({"steps": [{"takeoff": 2, "hold": 3}]}, "exactly one of"),
        ({"steps": [{"takeoff": 2, "speed": 3}]}, "unknown field(s) speed"),
        ({"steps": [{"type": "flip"}]}, "type 'flip' is not one of"),
        ({"steps": [{"takeoff": 2}], "colour": "red"}, "unknown mission field(s): colour"),
        ({"steps": [{"takeoff": float("nan")}]}, "outside"),
        ({"steps": [{"takeoff": 2}, {"hold": -1}]}, "step 2 (hold) duration: -1 is outside"),
        ([1, 2], "a mission is a table"),
    ],
)
def test_bad_missions_name_the_problem(doc, message):
    with pytest.raises(MissionError, match=None) as exc:
        mission_from_dict(doc)
    assert message in str(exc.value)


def test_bad_files(tmp_path):
    with pytest.raises(MissionError, match="no such file, nor a shipped mission") as exc:
        load_mission(tmp_path / "nope.toml")
    assert "the shipped missions are goto, hover, quality, sitl, steps, windy" in str(exc.value)
    bad = tmp_path / "bad.toml"
    bad.write_text("steps = [")
    with pytest.raises(MissionError, match="does not parse"):
        load_mission(bad)
    other = tmp_path / "m.txt"
    other.write_text("{}")
    with pytest.raises(MissionError, match=r"use a \.toml, \.yaml/\.yml or \.json file"):
        load_mission(other)
    as_json = tmp_path / "m.json"  # every settings file may be JSON too
    as_json.write_text('{"steps": [{"takeoff": 2.0}, {"hold": 1.0}, {"land": true}]}')
    assert [s.kind for s in load_mission(as_json).steps] == ["takeoff", "hold", "land"]


def test_shipped_missions_by_name():
    shipped = shipped_missions()
    assert {"hover", "steps", "sitl"} <= set(shipped)
    for name, path in shipped.items():  # each one loads, by name as by path
        assert load_mission(name) == load_mission(path)
    with pytest.raises(MissionError, match="the shipped missions are"):
        load_mission("step")  # a typo is refused, never another mission


def test_land_is_appended_and_max_altitude_enforced():
    m = mission_from_dict({"steps": [{"takeoff": 2}, {"hold": 1}]})
    assert m.steps[-1] == Step("land")
    with pytest.raises(MissionError, match="outside"):
        mission_from_dict({"steps": [{"takeoff": 2}, {"altitude": 12}]}, max_altitude_m=10)


def test_cli_flags_build_the_mission():
    args = build_parser().parse_args(["--takeoff-alt", "3", "--hold", "4", "--steps", "5, 2", "--step-hold", "1",
                                      "--position-hold"])
    conf = config_from_args(args)
    m = conf.mission
    assert m.describe() == "takeoff 3 m -> hold 4 s -> altitude 5 m -> hold 1 s -> altitude 2 m -> hold 1 s -> land"
    assert m.position_hold
    assert simple_mission(2.0, 0.0).describe() == "takeoff 2 m -> land"


def test_cli_mission_file_and_config_errors(tmp_path):
    conf = config_from_args(build_parser().parse_args(["--mission", str(MISSIONS / "hover.toml")]))
    assert conf.mission.name == "hover"
    with pytest.raises(ConfigError, match="--steps"):
        config_from_args(build_parser().parse_args(["--steps", "5,x"]))
    with pytest.raises(ConfigError, match="outside"):
        config_from_args(build_parser().parse_args(["--takeoff-alt", "40"]))
    with pytest.raises(ConfigError, match="hover thrust"):
        config_from_args(build_parser().parse_args(["--hover-thrust", "0.95"]))
    with pytest.raises(ConfigError, match="idle_thrust"):
        config_from_args(build_parser().parse_args(["--idle-thrust", "0.6"]))


def test_stop_timeout_fits_a_grace_period_and_is_checked():
    assert config_from_args(build_parser().parse_args([])).stop_timeout_s == 8.0
    assert config_from_args(build_parser().parse_args(["--stop-timeout-s", "5"])).stop_timeout_s == 5.0
    for bad in ("0", "-1", "nan", "100"):
        with pytest.raises(ConfigError, match=r"--stop-timeout-s .* must be within \(0, 60\]"):
            config_from_args(build_parser().parse_args(["--stop-timeout-s", bad]))


def test_parameter_file_overrides_and_rejects_unknown(tmp_path):
    conf = config_from_args(build_parser().parse_args([]))
    f = tmp_path / "p.toml"
    f.write_text("[altitude]\nvz_kp = 0.4\n[sequencer]\nmax_retries = 3\n[horizontal]\ntilt_max_rad = 0.1\n")
    load_parameters(f, conf)
    assert conf.altitude.vz_kp == 0.4 and conf.sequencer.max_retries == 3 and conf.horizontal.tilt_max_rad == 0.1
    f.write_text("[altitude]\nvz_kpp = 0.4\n")
    with pytest.raises(ConfigError, match="unknown parameter 'vz_kpp'"):
        load_parameters(f, conf)
    f.write_text("[altitude]\nvz_kp = 'fast'\n")
    with pytest.raises(ConfigError, match=r"\[altitude\] vz_kp: expected a number, got 'fast'"):
        load_parameters(f, conf)


def test_a_parameter_file_sits_between_the_defaults_and_the_flags(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text("sequencer:\n  max_retries: 3\n  backoff_s: 0.2\naltitude:\n  hover_thrust: 0.4\n")
    conf = config_from_args(build_parser().parse_args(["--params", str(f)]))
    assert (conf.sequencer.max_retries, conf.sequencer.backoff_s, conf.altitude.hover_thrust) == (3, 0.2, 0.4)
    conf = config_from_args(build_parser().parse_args(["--params", str(f), "--max-retries", "5",
                                                       "--hover-thrust", "0.45", "--yaw-deg", "90"]))
    assert (conf.sequencer.max_retries, conf.sequencer.backoff_s, conf.altitude.hover_thrust) == (5, 0.2, 0.45)
    assert conf.sequencer.yaw_rad == pytest.approx(math.pi / 2)
    # every flag's default is its dataclass's, and its help shows it
    conf = config_from_args(build_parser().parse_args([]))
    assert conf.sequencer == SequencerConfig() and conf.altitude == AltitudeGains()
    assert "retries per step (mode, arm, disarm, land) (8)" in " ".join(build_parser().format_help().split())


def test_parameter_file_rejects_floats_and_bools_for_integer_settings(tmp_path):
    conf = config_from_args(build_parser().parse_args([]))
    f = tmp_path / "p.toml"
    f.write_text("[sequencer]\nmax_retries = 3.5\n")
    with pytest.raises(ConfigError, match=r"\[sequencer\] max_retries: expected an integer, got 3.5 \(write it "
                                          r"without a decimal point\)"):
        load_parameters(f, conf)
    f.write_text("[sequencer]\nmin_stream_setpoints = 20.0\n")  # integral, but a float: still refused
    with pytest.raises(ConfigError, match=r"min_stream_setpoints: expected an integer, got 20\.0"):
        load_parameters(f, conf)
    f.write_text("[sequencer]\nmax_retries = true\n")
    with pytest.raises(ConfigError, match="max_retries: expected an integer, got True"):
        load_parameters(f, conf)
    assert conf.sequencer.max_retries == 8 and isinstance(conf.sequencer.max_retries, int)
    # an integer for a float setting is fine, and stored as a float
    f.write_text("[sequencer]\nstream_s = 2\nmax_retries = 4\n[altitude]\nvz_kp = true\n")
    with pytest.raises(ConfigError, match="vz_kp: expected a number, got True"):
        load_parameters(f, conf)
    f.write_text("[sequencer]\nstream_s = 2\nmax_retries = 4\n")
    load_parameters(f, conf)
    assert conf.sequencer.stream_s == 2.0 and isinstance(conf.sequencer.stream_s, float)
    assert conf.sequencer.max_retries == 4
    f.write_text("[motors]\nx = 1\n")
    with pytest.raises(ConfigError, match="unknown section"):
        load_parameters(f, conf)


def test_goto_short_and_long_forms_and_wind(tmp_path):
    f = tmp_path / "m.toml"
    f.write_text('position_hold = true\nwind = { speed_m_s = 5, from_deg = 270, gust_rms_m_s = 1 }\n'
                 '[[steps]]\ntakeoff = 3\n[[steps]]\ngoto = { north_m = 3, east_m = -2, up_m = 5 }\n'
                 '[[steps]]\ntype = "goto"\neast_m = 1\ntolerance_m = 0.2\n')
    m = load_mission(f)
    assert m.steps[1] == Step("goto", altitude_m=5.0, north_m=3.0, east_m=-2.0)
    assert m.steps[2] == Step("goto", east_m=1.0, tolerance_m=0.2)
    assert m.describe() == "takeoff 3 m -> goto north 3 m, east -2 m, up 5 m -> goto east 1 m -> land"
    # from the west: the air moves east
    assert m.wind is not None and m.wind.gust_rms_m_s == 1.0
    n, e, d = m.wind.ned_m_s()
    assert n == pytest.approx(0.0, abs=1e-9) and e == pytest.approx(5.0) and d == 0.0


@pytest.mark.parametrize(
    ("doc", "message"),
    [
        ({"position_hold": True, "steps": [{"takeoff": 2}, {"goto": {}}]}, "step 2 (goto): write goto"),
        ({"position_hold": True, "steps": [{"takeoff": 2}, {"goto": {"north": 3}}]}, "unknown field(s) north"),
        ({"position_hold": True, "steps": [{"takeoff": 2}, {"goto": {"north_m": 5000}}]}, "5000 is outside"),
        ({"position_hold": True, "steps": [{"takeoff": 2}, {"goto": {"up_m": float("inf")}}]}, "outside"),
        ({"steps": [{"takeoff": 2}, {"goto": {"north_m": 3}}]}, "a horizontal goto needs position_hold"),
        ({"steps": [{"takeoff": 2}], "wind": {"speed_m_s": 50}}, "wind speed_m_s: 50 is outside"),
        ({"steps": [{"takeoff": 2}], "wind": {"direction": 3}}, "wind: unknown field(s) direction"),
        ({"steps": [{"takeoff": 2}], "wind": 5}, "wind: expected a table"),
    ],
)
def test_bad_gotos_and_winds_name_the_problem(doc, message):
    with pytest.raises(MissionError) as exc:
        mission_from_dict(doc)
    assert message in str(exc.value)


def test_an_up_only_goto_needs_no_position_hold():
    m = mission_from_dict({"steps": [{"takeoff": 2}, {"goto": {"up_m": 4}}]})
    assert m.steps[1].altitude_m == 4.0 and m.steps[1].north_m is None
