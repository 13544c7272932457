"""PX4 ``.msg`` text -> a message definition, and its ROS 2 type hash (RIHS01, REP 2011).

The subset PX4's uORB messages use: primitive fields, fixed arrays ``type[N]``, nested messages of
the same package (``PositionSetpoint current``), constants ``type NAME = value`` and comments.
Strings and sequences (``type[]``, ``type[<=N]``) are refused: uORB has none.

RIHS01 (rosidl_generator_type_description): the sha256 of the JSON (``separators=(', ', ': ')``,
keys in this order) of ``{"type_description": {"type_name": "px4_msgs/msg/<Type>", "fields":
[{"name", "type": {"type_id", "capacity", "string_capacity", "nested_type_name"}}...]},
"referenced_type_descriptions": [every nested type, recursively, sorted by type_name]}``.
Constants, comments and default values take no part. ``type_id`` is FieldType.msg's number
(+48 for a fixed array, whose ``capacity`` is its length); ``.msg`` ``char`` is ``uint8`` and
``byte`` is ``octet`` once rosidl turns the .msg into IDL. PX4 builds its hashes exactly so
(package ``px4_msgs``), which is what puts them in its Zenoh keys.
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from .errors import MsgDefError, UnknownType

PACKAGE = "px4_msgs"

# .msg type -> (struct format char, size in bytes, FieldType id)
PRIMITIVES: dict[str, tuple[str, int, int]] = {
    "bool": ("?", 1, 15),
    "byte": ("B", 1, 16),
    "char": ("B", 1, 3),
    "int8": ("b", 1, 2),
    "uint8": ("B", 1, 3),
    "int16": ("h", 2, 4),
    "uint16": ("H", 2, 5),
    "int32": ("i", 4, 6),
    "uint32": ("I", 4, 7),
    "int64": ("q", 8, 8),
    "uint64": ("Q", 8, 9),
    "float32": ("f", 4, 10),
    "float64": ("d", 8, 11),
}
NESTED_TYPE_ID = 1
ARRAY_OFFSET = 48

_NAME = r"[A-Za-z][A-Za-z0-9_]*"
_FIELD_RE = re.compile(rf"^({_NAME}(?:/{_NAME})?)(\[[^\]]*\])?\s+({_NAME})\s*$")
_CONST_RE = re.compile(rf"^({_NAME})\s+({_NAME})\s*=\s*(.+?)\s*$")


@dataclass(frozen=True)
class Field:
    name: str
    type: str  # a primitive ("float32") or a message type name ("PositionSetpoint")
    array: int | None = None  # fixed array length, None for a scalar

    @property
    def primitive(self) -> bool:
        return self.type in PRIMITIVES


@dataclass(frozen=True)
class MsgDef:
    name: str  # "VehicleStatus"
    fields: tuple[Field, ...]
    constants: Mapping[str, int | float | bool] = field(default_factory=dict)
    topics: tuple[str, ...] = ()  # the uORB topics of this type ("# TOPICS" lines, else snake_case name)

    @property
    def type_name(self) -> str:
        return f"{PACKAGE}/msg/{self.name}"


def snake_case(type_name: str) -> str:
    """PX4's topic name for a message file name: VehicleLocalPosition -> vehicle_local_position."""
    return re.sub(r"(?<!^)(?=[A-Z])", "_", type_name).lower()


def _constant_value(type_: str, text: str) -> int | float | bool:
    try:
        return _parse_constant(type_, text)
    except ValueError:
        raise MsgDefError(f"constant of type {type_!r} = {text!r} not supported") from None


def _parse_constant(type_: str, text: str) -> int | float | bool:
    if type_ == "bool":
        if text.lower() in ("true", "1"):
            return True
        if text.lower() in ("false", "0"):
            return False
    elif type_ in ("float32", "float64"):
        return float(text)
    elif type_ in PRIMITIVES:
        return int(text, 0)
    raise ValueError(text)


def parse_msg(name: str, text: str) -> MsgDef:
    """Parse one .msg file's text (``name`` is the type name, the file name without .msg)."""
    if not re.fullmatch(_NAME, name):
        raise MsgDefError(f"bad message type name {name!r}")
    fields: list[Field] = []
    constants: dict[str, int | float | bool] = {}
    topics: list[str] = []
    for lineno, raw in enumerate(text.splitlines(), 1):
        stripped = raw.strip()
        if stripped.startswith("# TOPICS "):
            topics.extend(stripped[len("# TOPICS "):].split())
            continue
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        where = f"{name}.msg line {lineno}"
        if "=" in line:
            m = _CONST_RE.match(line)
            if not m:
                raise MsgDefError(f"{where}: cannot parse constant {line!r}")
            constants[m.group(2)] = _constant_value(m.group(1), m.group(3))
            continue
        m = _FIELD_RE.match(line)
        if not m:
            raise MsgDefError(f"{where}: cannot parse field {line!r}")
        type_, dims, fname = m.groups()
        if type_ in ("string", "wstring"):
            raise MsgDefError(f"{where}: strings are not supported ({line!r})")
        type_ = type_.rsplit("/", 1)[-1]
        array = None
        if dims is not None:
            inner = dims[1:-1]
            if not inner.isdigit() or int(inner) <= 0:
                raise MsgDefError(f"{where}: only fixed arrays type[N] are supported ({line!r})")
            array = int(inner)
        if any(f.name == fname for f in fields):
            raise MsgDefError(f"{where}: duplicate field {fname!r}")
        fields.append(Field(fname, type_, array))
    if not fields:
        raise MsgDefError(f"{name}.msg has no fields")
    return MsgDef(name, tuple(fields), constants, tuple(topics) or (snake_case(name),))


Resolver = Callable[[str], MsgDef]


def _describe(defn: MsgDef) -> dict:
    out = []
    for f in defn.fields:
        if f.primitive:
            type_id, nested = PRIMITIVES[f.type][2], ""
        else:
            type_id, nested = NESTED_TYPE_ID, f"{PACKAGE}/msg/{f.type}"
        if f.array is not None:
            type_id += ARRAY_OFFSET
        out.append({"name": f.name, "type": {"type_id": type_id, "capacity": f.array or 0,
                                             "string_capacity": 0, "nested_type_name": nested}})
    return {"type_name": defn.type_name, "fields": out}


def type_description(defn: MsgDef, resolve: Resolver | None = None) -> dict:
    """The hashable TypeDescription of ``defn`` (nested types looked up with ``resolve``)."""
    referenced: dict[str, dict] = {}
    pending = [f.type for f in defn.fields if not f.primitive]
    while pending:
        name = pending.pop()
        if f"{PACKAGE}/msg/{name}" in referenced:
            continue
        if resolve is None:
            raise UnknownType(f"{defn.name} nests {name}, and no resolver was given")
        nested = resolve(name)
        referenced[nested.type_name] = _describe(nested)
        pending.extend(f.type for f in nested.fields if not f.primitive)
    return {"type_description": _describe(defn),
            "referenced_type_descriptions": [referenced[k] for k in sorted(referenced)]}


def type_hash(defn: MsgDef, resolve: Resolver | None = None) -> str:
    """The 64 hex digits of the RIHS01 hash (without the ``RIHS01_`` prefix)."""
    text = json.dumps(type_description(defn, resolve), separators=(", ", ": "), ensure_ascii=True,
                      allow_nan=False, sort_keys=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()
