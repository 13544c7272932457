"""The recorder's core: Zenoh key + msgpack payload in, MCAP (JSON messages with the JSON
Schema of their msgspec Struct) out. No Zenoh here: testable alone."""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path
from typing import BinaryIO

import msgspec
from mcap.writer import CompressionType, Writer

from schemas import keys
from schemas.codec import DecodeError, decode
from schemas.jsonschema import dumps, json_schema
from schemas.keys import Topic
from schemas.messages import SCHEMA_VERSION


def topic_for_key(key: str) -> Topic | None:
    """The Topic a concrete key belongs to (``uav/<v>/<suffix>``), or None."""
    parts = key.split("/", 2)
    if len(parts) < 3 or parts[0] != keys.ROOT:
        return None
    suffix = parts[2]
    for t in keys.TOPICS:
        if t.suffix == suffix or (t.suffix.endswith("/*") and suffix.startswith(t.suffix[:-1])
                                  and "/" not in suffix[len(t.suffix) - 1:]):
            return t
    return None


CHUNK_BYTES = 8 * 1024 * 1024


class McapSink:
    """Writes decoded messages as JSON; one channel per key, one schema per message type."""

    def __init__(self, path: Path, metadata: dict[str, str] | None = None) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: BinaryIO = self.path.open("wb")
        # 8 MiB chunks: the writer keeps one index entry per chunk for the file's summary (about
        # 1.5 kB with a dozen channels); at 1 MiB a 30 min flight at 1 kHz made 9000 of them,
        # 14 MB of growth. SIGTERM flushes the open chunk; only a SIGKILL loses it (~2 s at 1 kHz).
        self._writer = Writer(self._file, compression=CompressionType.ZSTD, chunk_size=CHUNK_BYTES)
        self._writer.start(profile="", library=f"flightstack-recorder schema v{SCHEMA_VERSION}")
        if metadata:
            self._writer.add_metadata("flightstack", metadata)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self._json = msgspec.json.Encoder()
        self.written = 0
        self.rejected: dict[str, int] = {}
        self.closed = False

    def _channel(self, key: str, topic: Topic) -> int:
        ch = self._channels.get(key)
        if ch is None:
            name = topic.schema.__name__
            sid = self._schemas.get(name)
            if sid is None:
                sid = self._writer.register_schema(
                    name=f"flightstack.{name}", encoding="jsonschema",
                    data=dumps(json_schema(topic.schema)).encode(),
                )
                self._schemas[name] = sid
            ch = self._writer.register_channel(topic=key, message_encoding="json", schema_id=sid,
                                               metadata={"schema": name})
            self._channels[key] = ch
        return ch

    def write(self, key: str, payload: bytes, recv_us: int) -> bool:
        """Record one sample; False (and counted) when it is not a valid message of its key."""
        topic = topic_for_key(key)
        if topic is None:
            self.rejected[key] = self.rejected.get(key, 0) + 1
            return False
        try:
            msg = decode(topic.schema, payload)
        except DecodeError:
            self.rejected[key] = self.rejected.get(key, 0) + 1
            return False
        seq = self._seq.get(key, 0) + 1
        self._seq[key] = seq
        pub_us = getattr(msg, "pub_us", 0) or recv_us
        self._writer.add_message(self._channel(key, topic), log_time=recv_us * 1000,
                                 data=self._json.encode(msg), publish_time=pub_us * 1000, sequence=seq)
        self.written += 1
        return True

    def close(self) -> None:
        if not self.closed:
            self._writer.finish()
            self._file.close()
            self.closed = True


def _nan_back(info: msgspec.inspect.Type, value: object) -> object:
    """JSON has no NaN or inf (msgspec writes them as null): where the schema says a plain
    float, a null was a non-finite float; read it back as NaN (lists, dicts, tuples, structs)."""
    mi = msgspec.inspect
    if value is None:
        return float("nan") if isinstance(info, mi.FloatType) else None
    if isinstance(info, mi.StructType) and isinstance(value, dict):
        return {f.name: _nan_back(f.type, value[f.name]) for f in info.fields if f.name in value}
    if isinstance(info, mi.DictType) and isinstance(value, dict):
        return {k: _nan_back(info.value_type, v) for k, v in value.items()}
    if isinstance(info, mi.ListType) and isinstance(value, list):
        return [_nan_back(info.item_type, v) for v in value]
    if isinstance(info, mi.TupleType) and isinstance(value, list):
        return [_nan_back(t, v) for t, v in zip(info.item_types, value, strict=False)]
    if isinstance(info, mi.UnionType):
        for t in info.types:
            if isinstance(t, mi.StructType | mi.DictType | mi.ListType | mi.TupleType):
                return _nan_back(t, value)
    return value


SCHEMAS_BY_NAME = {f"flightstack.{t.schema.__name__}": t.schema for t in keys.TOPICS}


@cache
def _type_info(struct: type) -> msgspec.inspect.Type:
    return msgspec.inspect.type_info(struct)


def read_mcap(path: Path, topics: set[str] | None = None, counts: dict[str, int] | None = None,
              drop_fields: frozenset[str] = frozenset(),
              max_rate_hz: dict[str, float] | None = None) -> dict[str, list]:
    """Every message of a flightstack recording, decoded into its Struct, per key, in log order.

    ``topics``: decode only these keys (a long flight's IMU and estimator streams are millions of
    messages); ``counts`` is filled with the number of messages of every key, decoded or not;
    ``drop_fields``: top-level fields left at their defaults (e.g. an estimate's covariance,
    225 numbers a sample); ``max_rate_hz``: keys decimated to at most this rate (by receive
    time; the first message is always kept)."""
    from mcap.reader import make_reader

    out: dict[str, list] = {}
    min_gap_ns = {k: int(1e9 / hz) for k, hz in (max_rate_hz or {}).items() if hz > 0}
    last_kept_ns: dict[str, int] = {}
    with Path(path).open("rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            if counts is not None:
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if topics is not None and channel.topic not in topics:
                continue
            gap = min_gap_ns.get(channel.topic)
            if gap is not None:
                last = last_kept_ns.get(channel.topic)
                if last is not None and message.log_time - last < gap:
                    continue
                last_kept_ns[channel.topic] = message.log_time
            struct = SCHEMAS_BY_NAME.get(schema.name) if schema else None
            if struct is None:
                continue
            raw = json.loads(message.data)
            for name in drop_fields:
                raw.pop(name, None)
            doc = _nan_back(_type_info(struct), raw)
            out.setdefault(channel.topic, []).append(msgspec.convert(doc, struct))
    return out
