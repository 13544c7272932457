"""XCDR1 (plain CDR) encoding and decoding of PX4 uORB messages, as PX4's Zenoh module sends them.

A payload is the 4-byte encapsulation header (``00 01`` = CDR little endian, ``00 00`` = big
endian, then 2 option bytes) and the fields in ``.msg`` order, each primitive aligned to its own
size counted from the first byte after the header, nested messages inlined, fixed arrays as their
elements. PX4 sends its whole serialisation buffer: bytes after the last field are padding (not
zeroed: they hold stale stack bytes) and are ignored.

Each type is compiled once into a ``struct.Struct`` (explicit pad bytes) and a generated function
that turns the flat tuple into a dict (or a msgspec Struct), so a decode is one ``unpack_from``
and one call. Pure: no I/O but reading the checked-in ``msg/*.msg`` files in ``Registry.default``.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Mapping
from functools import cache
from pathlib import Path
from typing import Any

import msgspec

from .errors import BadEncapsulation, EncodeError, HashMismatch, MsgDefError, TruncatedPayload, UnknownType
from .msgdef import PRIMITIVES, MsgDef, parse_msg, type_hash

HEADER_LE = b"\x00\x01\x00\x00"
HEADER_BE = b"\x00\x00\x00\x00"
MSG_DIR = Path(__file__).with_name("msg")

# (name, type, array length or None, sub-plan for a nested message or None)
_Plan = tuple[tuple[str, str, int | None, "tuple | None"], ...]


def _zero(type_: str) -> Any:
    return False if type_ == "bool" else 0.0 if type_.startswith("float") else 0


class Codec:
    """Encoder/decoder of one message type. Build them through a Registry."""

    def __init__(self, defn: MsgDef, registry: Registry):
        self.defn = defn
        self.name = defn.name
        self.hash = type_hash(defn, registry.msgdef)
        self._plan = self._make_plan(defn, registry, ())
        fmt: list[str] = []
        self.offsets: dict[str, int] = {}  # "q_d" -> byte offset after the header (first element)
        self.size = self._layout(self._plan, fmt, 0, "")  # bytes of the fields (no header, no padding)
        self._fmt = "".join(fmt)
        self._le = struct.Struct("<" + self._fmt)
        self._be: struct.Struct | None = None
        self._to_dict = self._compile(self._plan, None)
        self._struct_type: type | None = None
        self._to_struct = None

    # --- layout --------------------------------------------------------------------------------
    @staticmethod
    def _make_plan(defn: MsgDef, registry: Registry, seen: tuple[str, ...]) -> _Plan:
        if defn.name in seen:
            raise MsgDefError(f"{defn.name} contains itself ({' -> '.join((*seen, defn.name))})")
        plan = []
        for f in defn.fields:
            sub = None if f.primitive else Codec._make_plan(registry.msgdef(f.type), registry, (*seen, defn.name))
            plan.append((f.name, f.type, f.array, sub))
        return tuple(plan)

    def _layout(self, plan: _Plan, fmt: list[str], offset: int, prefix: str) -> int:
        for name, type_, array, sub in plan:
            for i in range(array or 1):
                path = f"{prefix}{name}" if array is None else f"{prefix}{name}[{i}]"
                if sub is not None:
                    self.offsets.setdefault(prefix + name, offset)
                    offset = self._layout(sub, fmt, offset, path + ".")
                    continue
                char, size, _ = PRIMITIVES[type_]
                pad = -offset % size
                if pad:
                    fmt.append(f"{pad}x")
                offset += pad
                self.offsets.setdefault(prefix + name, offset)
                if array is not None and i == 0 and sub is None:
                    fmt.append(f"{array}{char}")
                    offset += size * array
                    break
                fmt.append(char)
                offset += size
        return offset

    # --- decode --------------------------------------------------------------------------------
    def _compile(self, plan: _Plan, classes: dict[int, type] | None):
        """Generate ``build(v) -> dict | Struct`` from the flat tuple ``v``."""
        namespace: dict[str, Any] = {}
        counter = [0]

        def expr(plan: _Plan, cls: type | None) -> str:
            parts = []
            for name, _type, array, sub in plan:
                if sub is None and array is None:
                    item = f"v[{counter[0]}]"
                    counter[0] += 1
                elif sub is None:
                    item = f"list(v[{counter[0]}:{counter[0] + array}])"
                    counter[0] += array
                else:
                    sub_cls = classes[id(sub)] if classes is not None else None
                    items = [expr(sub, sub_cls) for _ in range(array or 1)]
                    item = f"[{', '.join(items)}]" if array is not None else items[0]
                parts.append(item if cls is not None else f"{name!r}: {item}")
            if cls is None:
                return "{" + ", ".join(parts) + "}"
            key = f"C{len(namespace)}"
            namespace[key] = cls
            return f"{key}({', '.join(parts)})"

        body = expr(plan, classes[id(plan)] if classes is not None else None)
        code = f"def build(v):\n    return {body}\n"
        exec(compile(code, f"<uorb decoder {self.name}>", "exec"), namespace)  # generated from the layout only
        return namespace["build"]

    def _unpack(self, payload: Any) -> tuple:
        try:
            view = memoryview(payload)
        except TypeError:
            raise BadEncapsulation(f"{self.name}: payload is {type(payload).__name__}, not bytes") from None
        if view.ndim != 1 or view.itemsize != 1:
            view = view.cast("B")
        if len(view) < 4:
            raise BadEncapsulation(f"{self.name}: {len(view)} bytes, no 4-byte CDR header")
        if view[0] != 0 or view[1] not in (0, 1):
            raise BadEncapsulation(f"{self.name}: encapsulation {bytes(view[:2]).hex()} is not plain CDR "
                                   "(0000 BE / 0001 LE)")
        if len(view) - 4 < self.size:
            raise TruncatedPayload(f"{self.name}: {len(view) - 4} bytes after the header, {self.size} needed")
        if view[1] == 1:
            return self._le.unpack_from(view, 4)
        if self._be is None:
            self._be = struct.Struct(">" + self._fmt)
        return self._be.unpack_from(view, 4)

    def decode(self, payload: bytes | bytearray | memoryview) -> dict[str, Any]:
        """The fields as a dict (arrays as lists, nested messages as dicts)."""
        return self._to_dict(self._unpack(payload))

    @property
    def struct_type(self) -> type:
        """A msgspec Struct class with this type's fields (nested types become Structs too)."""
        if self._struct_type is None:
            classes: dict[int, type] = {}
            self._struct_type = self._define(self._plan, self.name, classes)
            self._to_struct = self._compile(self._plan, classes)
        return self._struct_type

    @staticmethod
    def _define(plan: _Plan, name: str, classes: dict[int, type]) -> type:
        spec = []
        for fname, type_, array, sub in plan:
            if sub is not None:
                t: Any = Codec._define(sub, type_, classes)
            else:
                t = bool if type_ == "bool" else float if type_.startswith("float") else int
            spec.append((fname, list[t] if array is not None else t))
        cls = msgspec.defstruct(name, spec, array_like=False, kw_only=False)
        classes[id(plan)] = cls
        return cls

    def decode_struct(self, payload: bytes | bytearray | memoryview) -> Any:
        """The fields as an instance of ``struct_type``."""
        self.struct_type  # noqa: B018 - builds the classes and their decoder once
        return self._to_struct(self._unpack(payload))

    # --- encode --------------------------------------------------------------------------------
    def encode(self, value: Mapping[str, Any] | Any) -> bytes:
        """Header + fields, little endian. ``value``: a dict or an object with the fields as
        attributes (a msgspec Struct). A missing field (or None) is zero; an unknown key is an error."""
        flat: list[Any] = []
        self._flatten(self._plan, value, flat, "")
        try:
            return HEADER_LE + self._le.pack(*flat)
        except (struct.error, OverflowError, TypeError) as exc:
            raise EncodeError(f"{self.name}: {exc}") from None

    def _flatten(self, plan: _Plan, value: Any, out: list[Any], prefix: str) -> None:
        if isinstance(value, Mapping):
            unknown = set(value) - {p[0] for p in plan}
            if unknown:
                raise EncodeError(f"{self.name}: unknown field(s) {', '.join(sorted(prefix + u for u in unknown))}")
            get = value.get
        else:
            def get(name, default=None, _v=value):
                return getattr(_v, name, default)
        for name, type_, array, sub in plan:
            v = get(name)
            path = prefix + name
            if array is None:
                items = (v,)
            elif v is None:
                items = (None,) * array
            else:
                if isinstance(v, (str, bytes, Mapping)) or not isinstance(v, Iterable):
                    raise EncodeError(f"{self.name}: {path} must be a sequence of {array}")
                items = tuple(v)
                if len(items) != array:
                    raise EncodeError(f"{self.name}: {path} has {len(items)} elements, {array} expected")
            for item in items:
                if sub is not None:
                    self._flatten(sub, {} if item is None else item, out, path + ".")
                elif item is None:
                    out.append(_zero(type_))
                elif type_ == "bool" and isinstance(item, (str, bytes, float, Mapping)):
                    raise EncodeError(f"{self.name}: {path} must be a bool, not {type(item).__name__}")
                else:
                    out.append(item)


class Registry:
    """The message definitions we know, by type name, with their codecs and hashes."""

    def __init__(self, defs: Iterable[MsgDef]):
        self._defs = {d.name: d for d in defs}
        self._codecs: dict[str, Codec] = {}
        self._topics = {t: d.name for d in self._defs.values() for t in d.topics}

    @classmethod
    def from_texts(cls, texts: Mapping[str, str]) -> Registry:
        return cls(parse_msg(name, text) for name, text in texts.items())

    @classmethod
    def from_dir(cls, path: Path) -> Registry:
        return cls.from_texts({p.stem: p.read_text(encoding="utf-8") for p in sorted(Path(path).glob("*.msg"))})

    @staticmethod
    @cache
    def default() -> Registry:
        """The checked-in definitions (msg/*.msg, PX4 v1.17.0-alpha1-755-g02e73e3b6f)."""
        return Registry.from_dir(MSG_DIR)

    @property
    def types(self) -> list[str]:
        return sorted(self._defs)

    def msgdef(self, name: str) -> MsgDef:
        try:
            return self._defs[name]
        except KeyError:
            raise UnknownType(f"no definition for message type {name!r}") from None

    def codec(self, name: str, advertised_hash: str | None = None) -> Codec:
        """The codec of type ``name``; with ``advertised_hash`` (64 hex digits, as in a key) it
        raises HashMismatch unless our definition hashes the same."""
        c = self._codecs.get(name)
        if c is None:
            c = self._codecs[name] = Codec(self.msgdef(name), self)
        if advertised_hash is not None and advertised_hash.lower() != c.hash:
            raise HashMismatch(f"{name}: peer advertises RIHS01_{advertised_hash}, our .msg hashes to RIHS01_{c.hash}")
        return c

    def type_for_topic(self, topic: str) -> str:
        """The message type of a uORB topic we have a definition for (``vehicle_status`` ->
        ``VehicleStatus``; ``vehicle_mocap_odometry`` -> ``VehicleOdometry``)."""
        try:
            return self._topics[topic]
        except KeyError:
            raise UnknownType(f"no definition lists topic {topic!r}") from None
