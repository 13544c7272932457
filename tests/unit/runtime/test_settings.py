"""The one settings mechanism (services/runtime/settings.py): files, NAME=VALUE flags, typed coercion."""

import json
from dataclasses import dataclass

import pytest

from services.runtime.settings import ConfigError, coerce_fields, override, parse_assignments, read_table


@dataclass
class Gains:
    retries: int = 3
    kp: float = 1.0
    limit_m: float | None = None
    enabled: bool = True
    mode: str = "attitude"


def test_file_values_must_have_the_fields_type():
    assert coerce_fields(Gains, {"retries": 4, "kp": 2, "limit_m": 1, "enabled": False, "mode": "position"},
                         "[g]") == {"retries": 4, "kp": 2.0, "limit_m": 1.0, "enabled": False, "mode": "position"}
    out = coerce_fields(Gains, {"kp": 2}, "[g]")
    assert isinstance(out["kp"], float)  # an integer written for a number is stored as a float
    for table, message in (
        ({"retries": 3.5}, r"\[g\] retries: expected an integer, got 3.5 \(write it without a decimal point\)"),
        ({"retries": True}, r"\[g\] retries: expected an integer, got True"),
        ({"kp": "fast"}, r"\[g\] kp: expected a number, got 'fast'"),
        ({"kp": True}, r"\[g\] kp: expected a number, got True"),
        ({"kp": float("inf")}, r"\[g\] kp: expected a finite number, got inf"),
        ({"limit_m": float("nan")}, r"limit_m: expected a finite number"),
        ({"enabled": 1}, r"enabled: expected true or false, got 1"),
        ({"mode": 2}, r"mode: expected str, got 2"),
        ({"kpp": 1.0}, r"\[g\]: unknown parameter 'kpp' \(known: enabled, kp, limit_m, mode, retries\)"),
    ):
        with pytest.raises(ConfigError, match=message):
            coerce_fields(Gains, table, "[g]")
    with pytest.raises(ConfigError, match="must be a table"):
        coerce_fields(Gains, [1, 2], "[g]")


def test_flag_values_are_read_as_what_they_spell():
    assert parse_assignments(["retries=5", "kp = 0.5", "enabled=false", "limit_m=2"], Gains, "--param") == {
        "retries": 5, "kp": 0.5, "enabled": False, "limit_m": 2.0}
    for items, message in ((["retries=5.5"], "retries: expected an integer"), (["kp=nan"], "finite"),
                           (["enabled=maybe"], "true or false"), (["kp"], "expected NAME=VALUE"),
                           (["nope=1"], "unknown parameter 'nope'")):
        with pytest.raises(ConfigError, match=message):
            parse_assignments(items, Gains, "--param")


def test_override_sets_only_the_named_fields():
    g = Gains()
    override(g, {"kp": 3}, "[g]")
    assert g == Gains(kp=3.0)
    with pytest.raises(ConfigError):
        override(g, {"retries": "many"}, "[g]")
    assert g.retries == 3  # a refused value changes nothing


def test_files_by_suffix_and_their_errors(tmp_path):
    (tmp_path / "a.toml").write_text("[g]\nkp = 2.0\n")
    (tmp_path / "a.yaml").write_text("g:\n  kp: 2.0\n")
    (tmp_path / "a.json").write_text(json.dumps({"g": {"kp": 2.0}}))
    for name in ("a.toml", "a.yaml", "a.json"):
        assert read_table(tmp_path / name, "parameter file") == {"g": {"kp": 2.0}}
    with pytest.raises(ConfigError, match=r"parameter file .*missing\.toml does not exist"):
        read_table(tmp_path / "missing.toml", "parameter file")
    (tmp_path / "bad.toml").write_text("kp = \n")
    with pytest.raises(ConfigError, match=r"bad\.toml does not parse"):
        read_table(tmp_path / "bad.toml", "parameter file")
    with pytest.raises(ConfigError, match=r"use a \.toml, \.yaml/\.yml or \.json file"):
        read_table(tmp_path / "a.ini", "parameter file")
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="must hold a table"):
        read_table(tmp_path / "list.yaml", "parameter file")

    class Mine(ValueError):
        pass

    with pytest.raises(Mine):
        read_table(tmp_path / "missing.toml", "x", error=Mine)
