"""One way every service reads its settings files and ``NAME=VALUE`` overrides.

A service's settings are dataclasses: each field is the single source of its default and unit
(in its name). A file (TOML, YAML or JSON, by suffix) or ``NAME=VALUE`` flags override fields,
every value checked against the field's type by one coercion (``msgspec.convert``): an integer
setting refuses 3.5 and ``true``, a number refuses ``"fast"`` and NaN, an unknown name lists the
known ones. Errors name the file, section and setting. Range checks stay with each dataclass
(its ``validate``/``__post_init__``), where the meaning of the value is known. Pure: no I/O
but reading the file it is given, so cores (the sim's parameters) use it too.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
import types
import typing
from pathlib import Path
from typing import Any

import msgspec
import yaml


class ConfigError(ValueError):
    """A configuration value that cannot work, with the setting named."""


def read_table(path: str | Path, what: str, error: type[Exception] = ConfigError) -> dict[str, Any]:
    """The top-level table of a .toml, .yaml/.yml or .json file; ``what`` names it in errors."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in (".toml", ".yaml", ".yml", ".json"):
        raise error(f"{what} {p}: use a .toml, .yaml/.yml or .json file")
    if not p.is_file():
        raise error(f"{what} {p} does not exist")
    text = p.read_text()
    try:
        if suffix == ".json":
            doc = json.loads(text)
        elif suffix in (".yaml", ".yml"):
            doc = yaml.safe_load(text)
        else:
            doc = tomllib.loads(text)
    except (ValueError, tomllib.TOMLDecodeError, yaml.YAMLError) as exc:
        raise error(f"{what} {p} does not parse: {exc}") from None
    if not isinstance(doc, dict):
        raise error(f"{what} {p} must hold a table of settings")
    return doc


def field_types(cls: type) -> dict[str, Any]:
    """Each dataclass field's resolved type (annotations may be strings)."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def _is_float(kind: Any) -> bool:
    if kind is float:
        return True
    return typing.get_origin(kind) in (typing.Union, types.UnionType) and float in typing.get_args(kind)


def coerce(value: Any, kind: Any, where: str, *, text: bool = False,
           error: type[Exception] = ConfigError) -> Any:
    """``value`` as ``kind`` or ``error`` naming ``where``. ``text``: the value came from a flag
    (``"3"``, ``"true"`` are read as what they spell); from a file, types must already match."""
    if kind is bool:
        expected = "true or false"
    elif kind is int:
        expected = "an integer"
    elif _is_float(kind):
        expected = "a number"
    else:
        expected = getattr(kind, "__name__", str(kind))
    try:
        out = msgspec.convert(value, kind, strict=not text)
    except msgspec.ValidationError:
        hint = " (write it without a decimal point)" if kind is int and isinstance(value, float) else ""
        raise error(f"{where}: expected {expected}, got {value!r}{hint}") from None
    if isinstance(out, float) and not math.isfinite(out):
        raise error(f"{where}: expected a finite number, got {value!r}")
    if _is_float(kind) and isinstance(out, int) and not isinstance(out, bool):
        out = float(out)  # an integer written for a float setting is stored as a float
    return out


def coerce_fields(cls: type, table: dict[str, Any], where: str, *, text: bool = False,
                  error: type[Exception] = ConfigError, noun: str = "parameter") -> dict[str, Any]:
    """``table`` (name -> value) checked against dataclass ``cls``: {name: typed value}."""
    if not isinstance(table, dict):
        raise error(f"{where} must be a table of {noun}s")
    kinds = field_types(cls)
    out: dict[str, Any] = {}
    for name, value in table.items():
        if name not in kinds:
            raise error(f"{where}: unknown {noun} {name!r} (known: {', '.join(sorted(kinds))})")
        out[name] = coerce(value, kinds[name], f"{where} {name}", text=text, error=error)
    return out


def override(obj: Any, table: dict[str, Any], where: str, error: type[Exception] = ConfigError) -> None:
    """Set the fields of dataclass instance ``obj`` named in ``table`` (checked, in place)."""
    for name, value in coerce_fields(type(obj), table, where, error=error).items():
        setattr(obj, name, value)


def parse_assignments(items: list[str] | None, cls: type, flag: str,
                      error: type[Exception] = ConfigError, noun: str = "parameter") -> dict[str, Any]:
    """``["NAME=VALUE", ...]`` from repeated ``flag`` -> {name: value typed as ``cls``'s field}."""
    table: dict[str, str] = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        if not sep:
            raise error(f"{flag} {item!r}: expected NAME=VALUE")
        table[name.strip()] = value.strip()
    return coerce_fields(cls, table, flag, text=True, error=error, noun=noun)
