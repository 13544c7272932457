"""The command line refuses what it does not know, with the valid choices, and every numeric
option of every command says its unit in --help."""

from __future__ import annotations

import argparse
import importlib
import re

import pytest

from services.cli import main as cli
from services.cli import tools

# a unit in the help text or metavar ("rad/s", "0..1", "seconds", "Hz"), or in the option's own
# name (--link-timeout-s), or a word that says what a unitless number counts
UNIT_WORD = re.compile(r"(?<![\w/])(s|ms|us|µs|m|m/s|Hz|deg|rad|rad/s|seconds|0\.\.1|unitless|number of|port|id|"
                       r"retries|baud|scale|priority|seed|instance)(?![\w/])", re.I)


UNIT_SUFFIX = re.compile(r"_(s|ms|us|hz|m|deg|rad_s|m_s)$")


def _parsers() -> dict[str, argparse.ArgumentParser]:
    parsers = {}
    for name, (module, _) in cli.SERVICES.items():
        parsers[name] = importlib.import_module(module).build_parser()
    for name, (module, _) in cli.TOOLS.items():
        mod = importlib.import_module(module)
        parsers[name] = mod.build_parser(name) if module == "services.cli.tools" else mod.build_parser()
    return parsers


def _numeric(action: argparse.Action) -> bool:
    if action.nargs == 0:  # a switch
        return False
    return action.type in (int, float) or (isinstance(action.default, (int, float))
                                           and not isinstance(action.default, bool))


def test_every_command_has_a_parser_and_every_number_a_unit():
    parsers = _parsers()
    assert set(parsers) == set(cli.SERVICES) | set(cli.TOOLS)
    missing, checked = [], 0
    for name, p in parsers.items():
        for action in p._actions:
            if not _numeric(action):
                continue
            checked += 1
            text = f"{action.help or ''} {action.metavar or ''}"
            if not (UNIT_WORD.search(text) or UNIT_SUFFIX.search(action.dest)):
                missing.append(f"flightstack {name} {'/'.join(action.option_strings) or action.dest}")
    assert checked > 60
    assert not missing, f"numeric options whose --help names no unit: {missing}"


def test_the_unit_check_catches_an_option_without_one():
    p = argparse.ArgumentParser()
    p.add_argument("--gain", type=float, help="the loop gain")
    p.add_argument("--rate-hz", type=float)
    flagged = [a.dest for a in p._actions if _numeric(a)
               and not (UNIT_WORD.search(f"{a.help or ''} {a.metavar or ''}") or UNIT_SUFFIX.search(a.dest))]
    assert flagged == ["gain"]


def test_an_unknown_command_is_refused_with_the_commands(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["fly"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'fly'" in err and "sitl" in err and "controller" in err


@pytest.mark.parametrize("argv", [["sim", "--imu-hz", "250", "--no-such-flag"], ["sitl", "--profle", "sim"],
                                  ["keys", "--vehicles", "1"]])
def test_an_unknown_flag_is_refused(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    assert exc.value.code == 2
    assert "unrecognized arguments" in capsys.readouterr().err


def test_status_refuses_an_unknown_service(capsys):
    assert tools.main("status", ["--wait-alive", "estimater", "--timeout", "0.1", "--listen", "none"]) == 2
    err = capsys.readouterr().err
    assert "unknown service estimater" in err and "estimator" in err


def test_cmd_refuses_an_unknown_mode_before_asking_the_bridge(capsys):
    assert tools.main("cmd", ["set_mode", "offbord", "--listen", "none"]) == 2
    err = capsys.readouterr().err
    assert "OFFBOARD" in err and "POSCTL" in err


def test_keys_refuses_a_vehicle_id_that_is_not_a_key_segment(capsys):
    with pytest.raises(SystemExit) as exc:
        tools.main("keys", ["--vehicle", "a/b"])
    assert exc.value.code == 2
    assert "must match" in capsys.readouterr().err


def test_px4_without_a_build_or_with_a_bad_param_is_one_line_and_exit_2(monkeypatch, capsys):
    from services.cli import px4
    from services.px4 import sitl as px4_sitl

    monkeypatch.delenv(px4_sitl.ENV_VAR, raising=False)
    assert px4.main([]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"no PX4 SITL given: pass --px4-sitl PATH or set {px4_sitl.ENV_VAR}" in err
    assert px4.main(["--param", "SIH_MASS=heavy"]) == 2
    assert "--param 'SIH_MASS=heavy' is not NAME=VALUE" in capsys.readouterr().err
    assert px4._params(["SIH_MASS=1.4", "SIH_T_MAX=8"]) == {"SIH_MASS": 1.4, "SIH_T_MAX": 8.0}


def test_report_of_a_folder_without_a_recording_is_exit_2(tmp_path, capsys):
    assert tools.main("report", [str(tmp_path)]) == 2
    assert f"{tmp_path / 'recording.mcap'} does not exist" in capsys.readouterr().err
