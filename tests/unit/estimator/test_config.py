"""The estimator's configuration layer: defaults, a parameter file per model, flags, and the
errors that name the bad setting."""

from __future__ import annotations

import json

import pytest

from services.estimator.config import BARO_ALT_MEAS_M, EstimatorConfigError, build_estimator_config, load_file
from services.estimator.models import default_params


def test_config_layers(tmp_path):
    f = tmp_path / "est.toml"
    f.write_text('model = "seed"\naltimeter = "baro"\n[params]\ngyro_z_meas_rad_s = 0.01\n'
                 '[params.seed]\naccel_meas_m_s2 = 0.9\n[params.default]\naccel_meas_m_s2 = 0.2\n')
    conf = build_estimator_config(load_file(f))
    assert conf.model == "seed" and conf.altimeter == "baro"
    assert conf.params.accel_meas_m_s2 == 0.9 and conf.params.gyro_z_meas_rad_s == 0.01
    assert conf.params.alt_meas_m == BARO_ALT_MEAS_M  # the barometer's noise when not given
    conf = build_estimator_config(load_file(f), model="default", altimeter="local_position",
                                  params={"gyro_z_meas_rad_s": 0.02})
    assert conf.params.accel_meas_m_s2 == 0.2 and conf.params.gyro_z_meas_rad_s == 0.02
    assert conf.params.alt_meas_m == default_params("default").alt_meas_m
    # the barometer is the default altimeter; an explicit alt_meas_m wins over its noise
    conf = build_estimator_config()
    assert conf.model == "default" and conf.altimeter == "baro" and conf.params.alt_meas_m == BARO_ALT_MEAS_M
    conf = build_estimator_config(params={"alt_meas_m": 0.2})
    assert conf.altimeter == "baro" and conf.params.alt_meas_m == 0.2
    # the default model's new parameters go through the same layers
    conf = build_estimator_config({"params": {"default": {"thrust_model": False, "gps_vel_meas_m_s": 0.1}}},
                                  params={"thrust_tau_s": 0.04})
    assert conf.params.thrust_model is False and conf.params.gps_vel_meas_m_s == 0.1
    assert conf.params.thrust_tau_s == 0.04
    j = tmp_path / "est.json"
    j.write_text(json.dumps({"model": "default", "params": {"alt_latency_comp": False, "init_samples": 10}}))
    conf = build_estimator_config(load_file(j))
    assert conf.params.alt_latency_comp is False and conf.params.init_samples == 10


@pytest.mark.parametrize(("data", "match"), [
    ({"model": "ukf"}, "model"),
    ({"altimeter": "gps"}, "altimeter"),
    ({"params": {"no_such": 1}}, "unknown estimator parameter"),
    ({"params": {"accel_meas_m_s2": "fast"}}, r"\[params\] accel_meas_m_s2: expected a number, got 'fast'"),
    ({"params": {"accel_meas_m_s2": float("nan")}}, "expected a finite number"),
    ({"params": {"thrust_model": 1}}, "thrust_model: expected true or false"),
    ({"params": {"init_samples": 2.5}}, "init_samples"),
    ({"params": {"max_dt_s": 0}}, "max_dt_s"),
])
def test_config_rejects_bad_values(data, match):
    with pytest.raises(EstimatorConfigError, match=match):
        build_estimator_config(data)


def test_config_file_errors(tmp_path):
    with pytest.raises(EstimatorConfigError, match="does not exist"):
        load_file(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("model = \n")
    with pytest.raises(EstimatorConfigError, match=r"bad\.toml"):
        load_file(bad)
    odd = tmp_path / "odd.toml"
    odd.write_text("speed = 3\n")
    with pytest.raises(EstimatorConfigError, match="unknown keys"):
        load_file(odd)
