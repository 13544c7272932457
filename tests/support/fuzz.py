"""Seeded fuzz cases: payloads for the stack's Zenoh keys (mutations of real messages, msgpack
level and byte level), MAVLink frames (random bytes, well-formed frames of random messages with
random field values, corrupted and truncated frames) and CDR samples for the uORB link.

Everything comes from one ``random.Random(seed)``: a failing case is replayed by its seed and index.
"""

from __future__ import annotations

import math
import random
import struct
import threading
from typing import Any

import msgspec

from schemas import keys
from schemas.codec import DecodeError, decode

# values that break a careless reader: non-finite and huge floats, the 64-bit integer limits (msgpack
# carries no more), wrong types
NASTY: tuple[Any, ...] = (math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, 2 ** 63, -(2 ** 63), 2 ** 64 - 1,
                          -1, 0, "", "x" * 300, None, True, [], {}, [1.0] * 40, b"\x00\xff", {"a": [None]})


def _paths(obj: Any, path: tuple = ()) -> list[tuple]:
    """Every leaf (and container) of a decoded msgpack object, as a path of keys and indices."""
    out = [path]
    if isinstance(obj, dict):
        for k, v in obj.items():
            out += _paths(v, (*path, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out += _paths(v, (*path, i))
    return out


def _set(obj: Any, path: tuple, value: Any) -> Any:
    if not path:
        return value
    parent = obj
    for p in path[:-1]:
        parent = parent[p]
    parent[path[-1]] = value
    return obj


def mutate_message(rng: random.Random, payload: bytes) -> bytes:
    """A real message's msgpack with one thing changed: a value (field or array element) replaced
    by a nasty one, a field removed, an array shortened or lengthened, or the whole thing replaced."""
    obj = msgspec.msgpack.decode(payload)
    paths = _paths(obj)
    path = rng.choice(paths)
    r = rng.random()
    if r < 0.6:
        obj = _set(obj, path, rng.choice(NASTY))
    elif r < 0.75 and path and isinstance(obj, dict | list):
        parent = obj
        for p in path[:-1]:
            parent = parent[p]
        if isinstance(parent, dict):
            parent.pop(path[-1], None)
        elif isinstance(parent, list) and parent:
            parent.pop()
    elif r < 0.9:
        target = obj
        for p in path:
            target = target[p]
        if isinstance(target, list):
            target.extend([rng.choice(NASTY)] * rng.randint(1, 5))
        else:
            obj = _set(obj, path, [target, target])
    else:
        obj = rng.choice(NASTY)
    return msgspec.msgpack.encode(obj)


def payloads(rng: random.Random, real: list[bytes], n: int) -> list[tuple[str, bytes]]:
    """``n`` (kind, payload) cases for one key, from the real payloads seen on it: random bytes,
    truncations, flipped bytes, field-level mutations and an empty payload."""
    out: list[tuple[str, bytes]] = [("empty", b"")]
    while len(out) < n:
        r = rng.random()
        base = rng.choice(real) if real else b"\x80"
        if r < 0.2 or not real:
            out.append(("random_bytes", rng.randbytes(rng.randint(1, 300))))
        elif r < 0.35:
            out.append(("truncated", base[:rng.randrange(len(base))]))
        elif r < 0.5:
            b = bytearray(base)
            for _ in range(rng.randint(1, 4)):
                b[rng.randrange(len(b))] = rng.randrange(256)
            out.append(("flipped", bytes(b)))
        else:
            out.append(("mutated", mutate_message(rng, base)))
    return out


# --- MAVLink ---------------------------------------------------------------------------------

_INT_RANGES = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767), "uint16_t": (0, 65535),
               "int32_t": (-2 ** 31, 2 ** 31 - 1), "uint32_t": (0, 2 ** 32 - 1),
               "int64_t": (-2 ** 63, 2 ** 63 - 1), "uint64_t": (0, 2 ** 64 - 1)}
_FLOATS = (math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 0.0, -0.0, 1e-45)


def _field_value(rng: random.Random, ftype: str, length: int) -> Any:
    if ftype == "char":
        return bytes(rng.randrange(256) for _ in range(max(1, length)))
    if length:
        return [_field_value(rng, ftype, 0) for _ in range(length)]
    if ftype in ("float", "double"):
        return rng.choice(_FLOATS) if rng.random() < 0.5 else rng.uniform(-1e6, 1e6)
    lo, hi = _INT_RANGES[ftype]
    return rng.choice((lo, hi, 0, 1)) if rng.random() < 0.5 else rng.randint(lo, hi)


def mavlink_message(rng: random.Random, mavlink_module: Any, msg_ids: list[int]) -> Any:
    """A message of one of ``msg_ids`` with random field values (extremes, NaN, random)."""
    cls = mavlink_module.mavlink_map[rng.choice(msg_ids)]
    values = [_field_value(rng, t, n) for t, n in zip(cls.fieldtypes, cls.array_lengths, strict=True)]
    return cls(*values)


def mavlink_frames(rng: random.Random, mav: Any, mavlink_module: Any, handled_ids: list[int], n: int
                   ) -> list[tuple[str, bytes]]:
    """``n`` (kind, datagram) cases as PX4's system would send them (``mav`` packs: its system and
    component, its sequence): well-formed frames of the messages the bridge handles and of any
    other message, with random fields; the same corrupted (a byte flipped: the CRC fails) or cut;
    random bytes; random bytes after a MAVLink 2 start byte."""
    all_ids = sorted(mavlink_module.mavlink_map)
    out: list[tuple[str, bytes]] = []
    while len(out) < n:
        r = rng.random()
        if r < 0.15:
            out.append(("random_bytes", rng.randbytes(rng.randint(1, 280))))
            continue
        if r < 0.25:
            out.append(("start_byte_junk", b"\xfd" + rng.randbytes(rng.randint(0, 280))))
            continue
        ids = handled_ids if r < 0.7 else all_ids
        try:
            frame = mavlink_message(rng, mavlink_module, ids).pack(mav)
        except (struct.error, OverflowError, TypeError, ValueError):
            continue  # a value pymavlink itself cannot pack: not a frame anyone can send
        r = rng.random()
        if r < 0.6:
            out.append(("well_formed", frame))
        elif r < 0.85:
            b = bytearray(frame)
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
            out.append(("corrupted", bytes(b)))
        else:
            out.append(("cut", frame[:rng.randrange(1, len(frame))]))
    return out


# --- CDR (PX4's uORB over Zenoh) -------------------------------------------------------------

CDR_HEADER_LE = b"\x00\x01\x00\x00"


def cdr_samples(rng: random.Random, real: bytes, n: int) -> list[tuple[str, bytes]]:
    """``n`` (kind, payload) cases from one real CDR sample: random bytes (with and without the
    little-endian header), truncations, flipped bytes, another encapsulation, and the real sample
    with random float bit patterns (NaN, inf) written over it."""
    out: list[tuple[str, bytes]] = []
    while len(out) < n:
        r = rng.random()
        if r < 0.15:
            out.append(("random_bytes", rng.randbytes(rng.randint(0, 200))))
        elif r < 0.3:
            out.append(("header_then_junk", CDR_HEADER_LE + rng.randbytes(rng.randint(0, 200))))
        elif r < 0.5:
            out.append(("truncated", real[:rng.randrange(len(real))]))
        elif r < 0.6:
            out.append(("encapsulation", bytes([0, rng.choice((0, 2, 3, 6, 7, 0x10))]) + real[2:]))
        elif r < 0.8:
            b = bytearray(real)
            for _ in range(rng.randint(1, 6)):
                b[rng.randrange(4, len(b))] = rng.randrange(256)
            out.append(("flipped", bytes(b)))
        else:
            b = bytearray(real)
            for _ in range(rng.randint(1, 4)):
                i = 4 + 4 * rng.randrange(max(1, (len(b) - 4) // 4))
                b[i:i + 4] = struct.pack("<f", rng.choice(_FLOATS))[:len(b) - i]
            out.append(("nasty_floats", bytes(b)))
    return out


# --- judging what the services published ---------------------------------------------------

class Published:
    """Every sample on the vehicle's keys, kept raw with its key: judged against the schemas after."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.samples: list[tuple[str, bytes]] = []

    def __call__(self, key: str, payload: bytes, _rx_us: int) -> None:
        with self.lock:
            self.samples.append((key, payload))

    def undecodable(self, vehicle: str = "1") -> list[str]:
        """Samples that their key's schema refuses: ``key: error``."""
        by_key = {t.key(vehicle): t.schema for t in keys.TOPICS if t.kind == "pub/sub" and "*" not in t.suffix}
        health = keys.SERVICE_STATUS.schema
        bad = []
        with self.lock:
            samples = list(self.samples)
        for key, payload in samples:
            schema = by_key.get(key) or (health if "/health/" in key else None)
            if schema is None:
                bad.append(f"{key}: a key of no topic")
                continue
            try:
                decode(schema, payload)
            except DecodeError as exc:
                bad.append(f"{key}: {exc}")
        return bad
