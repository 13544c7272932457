"""The estimator service's configuration (pure: parsing and validation, no I/O but reading the
file it is given).

Layers, each overriding the one before: the model's built-in defaults (``models.py``), a TOML or
JSON file (``--config``), then flags (``--model``, ``--altimeter``, ``--param NAME=VALUE``).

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
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from services.estimator.models import MODELS, EkfParams, default_params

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
    # publish the full covariance (n x n) in every EstimatorState
    publish_covariance: bool = True
    # an IMU sample processed this much later than its link's usual latency is backlog (after a
    # stall): filtered, but its estimate is not published (backlog.py)
    max_backlog_s: float = 0.1


_FIELDS = {f.name: f for f in dataclasses.fields(EkfParams)}


def _coerce(name: str, value: Any) -> Any:
    if name not in _FIELDS:
        known = ", ".join(sorted(_FIELDS))
        raise EstimatorConfigError(f"unknown estimator parameter {name!r} (known: {known})")
    default = getattr(EkfParams(), name)
    try:
        if isinstance(default, bool):
            if isinstance(value, str):
                v = value.strip().lower()
                if v not in ("1", "0", "true", "false", "yes", "no", "on", "off"):
                    raise ValueError(value)
                return v in ("1", "true", "yes", "on")
            if isinstance(value, bool | int):
                return bool(value)
            raise ValueError(value)
        if isinstance(default, int):
            f = float(value)
            if f != int(f):
                raise ValueError(value)
            return int(f)
        f = float(value)
        if not math.isfinite(f):
            raise ValueError(value)
        return f
    except (TypeError, ValueError):
        kind = type(default).__name__
        raise EstimatorConfigError(f"estimator parameter {name} = {value!r} is not a finite {kind}") from None


def parse_param_assignments(items: list[str] | None) -> dict[str, Any]:
    """``["NAME=VALUE", ...]`` -> {name: typed value}."""
    out: dict[str, Any] = {}
    for item in items or []:
        if "=" not in item:
            raise EstimatorConfigError(f"--param {item!r}: expected NAME=VALUE")
        k, v = item.split("=", 1)
        k = k.strip()
        out[k] = _coerce(k, v.strip())
    return out


def load_file(path: str | Path) -> dict[str, Any]:
    p = Path(path)
    if not p.is_file():
        raise EstimatorConfigError(f"estimator config file {p} does not exist")
    text = p.read_text()
    try:
        data = json.loads(text) if p.suffix.lower() == ".json" else tomllib.loads(text)
    except (ValueError, tomllib.TOMLDecodeError) as exc:
        raise EstimatorConfigError(f"estimator config file {p}: {exc}") from None
    if not isinstance(data, dict):
        raise EstimatorConfigError(f"estimator config file {p} must hold a table")
    allowed = {"model", "altimeter", "params", "imu_timeout_s", "publish_covariance"}
    unknown = set(data) - allowed
    if unknown:
        raise EstimatorConfigError(f"estimator config file {p}: unknown keys {sorted(unknown)} "
                                   f"(allowed: {sorted(allowed)})")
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
        over[k] = _coerce(k, v)
    over.update(params or {})
    if altimeter == "baro" and "alt_meas_m" not in over:
        over["alt_meas_m"] = BARO_ALT_MEAS_M
    try:
        prm = default_params(model, **over)
    except (TypeError, ValueError) as exc:
        raise EstimatorConfigError(str(exc)) from None
    timeout = imu_timeout_s if imu_timeout_s is not None else data.get("imu_timeout_s", 0.5)
    try:
        timeout = float(timeout)
    except (TypeError, ValueError):
        raise EstimatorConfigError(f"imu_timeout_s {timeout!r} is not a number") from None
    if not (math.isfinite(timeout) and timeout > 0):
        raise EstimatorConfigError(f"imu_timeout_s {timeout!r} must be > 0")
    return EstimatorConfig(model=model, altimeter=altimeter, params=prm, imu_timeout_s=timeout,
                           publish_covariance=bool(data.get("publish_covariance", True)))


def describe_params(prm: EkfParams) -> str:
    lines = []
    for f in dataclasses.fields(prm):
        lines.append(f"{f.name} = {getattr(prm, f.name)!r}")
    return "\n".join(lines)
