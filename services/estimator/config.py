"""The estimator service's configuration (pure: parsing and validation, no I/O but reading the
file it is given).

Layers, each overriding the one before: the model's built-in defaults (``models.py``), a TOML, YAML
or JSON file (``--config``), then flags (``--model``, ``--altimeter``, ``--param NAME=VALUE``).

File format (TOML shown; JSON with the same structure works too)::

    model = "default"             # or "seed"
    altimeter = "baro"            # or "local_position" (PX4's EKF2 height)
    [params]                      # any EkfParams field, for every model
    accel_meas_m_s2 = 0.1
    [params.seed]                 # only when the model is "seed"
    accel_meas_m_s2 = 0.5

With ``altimeter = "baro"`` and no explicit ``alt_meas_m``, the barometer's noise
(``BARO_ALT_MEAS_M``) replaces the model's default.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from services.estimator.models import MODELS, EkfParams, default_params
from services.runtime import settings

ALTIMETERS = ("baro", "local_position")
BARO_ALT_MEAS_M = 0.065  # barometer: PX4 SIH 1 Pa white noise, as PX4 streams it (pressure_alt)


class EstimatorConfigError(ValueError):
    """A configuration value that cannot work, with the setting named."""


@dataclass
class EstimatorConfig:
    model: str = "default"
    altimeter: str = "baro"
    params: EkfParams = field(default_factory=lambda: default_params("default"))
    # health: the service reports "degraded" when no IMU sample arrived for this long (host time)
    imu_timeout_s: float = 0.5
    # publish the full covariance (n x n) on estimator/covariance (COVARIANCE_HZ), beside the estimate
    publish_covariance: bool = True
    # an IMU sample processed this much later than its link's usual latency is backlog (after a
    # stall): filtered, but its estimate is not published (backlog.py)
    max_backlog_s: float = 0.1


COVARIANCE_HZ = 10.0  # EstimatorCovariance's rate: the IMU rate's estimate stays lean


def _coerce(name: str, value: Any, where: str = "[params]") -> Any:
    return settings.coerce_fields(EkfParams, {name: value}, where, error=EstimatorConfigError,
                                  noun="estimator parameter")[name]


def parse_param_assignments(items: list[str] | None) -> dict[str, Any]:
    """``["NAME=VALUE", ...]`` -> {name: typed value}."""
    return settings.parse_assignments(items, EkfParams, "--param", error=EstimatorConfigError,
                                      noun="estimator parameter")


_FILE_KEYS = ("model", "altimeter", "params", "imu_timeout_s", "publish_covariance")


def load_file(path: str | Path) -> dict[str, Any]:
    data = settings.read_table(path, "estimator config file", error=EstimatorConfigError)
    unknown = set(data) - set(_FILE_KEYS)
    if unknown:
        raise EstimatorConfigError(f"estimator config file {path}: unknown keys {sorted(unknown)} "
                                   f"(allowed: {sorted(_FILE_KEYS)})")
    return data


def build_estimator_config(file_data: dict[str, Any] | None = None, model: str | None = None,
                           altimeter: str | None = None, params: dict[str, Any] | None = None,
                           imu_timeout_s: float | None = None) -> EstimatorConfig:
    data = dict(file_data or {})
    model = model or data.get("model") or "default"
    if model not in MODELS:
        raise EstimatorConfigError(f"estimator model {model!r} is not one of {', '.join(MODELS)}")
    altimeter = altimeter or data.get("altimeter") or "baro"
    if altimeter not in ALTIMETERS:
        raise EstimatorConfigError(f"altimeter {altimeter!r} is not one of {', '.join(ALTIMETERS)}")
    over: dict[str, Any] = {}
    table = data.get("params", {}) or {}
    if not isinstance(table, dict):
        raise EstimatorConfigError("[params] must be a table of estimator parameters")
    per_model: dict[str, Any] = {}
    for k, v in table.items():
        if k in MODELS:
            if not isinstance(v, dict):
                raise EstimatorConfigError(f"[params.{k}] must be a table")
            if k == model:
                per_model = v
            continue
        over[k] = _coerce(k, v)
    for k, v in per_model.items():
        over[k] = _coerce(k, v, f"[params.{model}]")
    over.update(params or {})
    if altimeter == "baro" and "alt_meas_m" not in over:
        over["alt_meas_m"] = BARO_ALT_MEAS_M
    try:
        prm = default_params(model, **over)
    except (TypeError, ValueError) as exc:
        raise EstimatorConfigError(str(exc)) from None
    timeout = imu_timeout_s if imu_timeout_s is not None else data.get("imu_timeout_s", 0.5)
    timeout = settings.coerce(timeout, float, "imu_timeout_s", error=EstimatorConfigError)
    if not timeout > 0:
        raise EstimatorConfigError(f"imu_timeout_s {timeout!r} must be > 0")
    covariance = settings.coerce(data.get("publish_covariance", True), bool, "publish_covariance",
                                 error=EstimatorConfigError)
    return EstimatorConfig(model=model, altimeter=altimeter, params=prm, imu_timeout_s=timeout,
                           publish_covariance=covariance)


def describe_params(prm: EkfParams) -> str:
    lines = []
    for f in dataclasses.fields(prm):
        lines.append(f"{f.name} = {getattr(prm, f.name)!r}")
    return "\n".join(lines)
