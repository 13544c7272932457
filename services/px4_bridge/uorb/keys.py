"""PX4 Zenoh key expressions and rmw_zenoh liveliness tokens, parsed and built (pure).

Data keys (PX4's Zenoh module, rmw_zenoh style, ROS domain 0)::

    0/fmu/out/<topic>/px4_msgs::msg::dds_::<Type>_/RIHS01_<64 hex>    PX4 publishes
    0/fmu/in/<topic>/px4_msgs::msg::dds_::<Type>_/RIHS01_<64 hex>     PX4 subscribes

Liveliness tokens (one per PX4 publisher ``MP`` / subscription ``MS``, and its node ``NN``)::

    @ros2_lv/<domain>/<zid>/<nid>/<eid>/<MP|MS|NN>/<enclave>/<namespace>/<node>/<%fmu%out%topic>/<type>/RIHS01_<hash>/<qos>

(``%`` stands for ``/`` inside one chunk; an empty namespace or enclave is ``%``.)

The sample attachment rmw_zenoh defines (PX4 sends it on every sample, 33 bytes): int64
sequence number, int64 source timestamp (PX4: its boot clock in microseconds), a length byte (16)
and the 16-byte publisher GID, little endian.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass

from .errors import BadKey

TYPE_PREFIX = "px4_msgs::msg::dds_::"
HASH_PREFIX = "RIHS01_"
_HASH_RE = re.compile(r"RIHS01_([0-9a-f]{64})")
_TYPE_RE = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)::msg::dds_::([A-Za-z][A-Za-z0-9_]*)_")
_TOPIC_RE = re.compile(r"[a-z0-9_]+")
_ATTACHMENT = struct.Struct("<qqB")
KINDS = {"MP": "publisher", "MS": "subscription", "NN": "node", "SS": "service", "SC": "client"}


@dataclass(frozen=True)
class TopicKey:
    """One PX4 data key: ``direction`` is "out" (PX4 -> us) or "in" (us -> PX4)."""

    direction: str
    topic: str
    type_name: str  # "VehicleStatus"
    hash: str  # 64 hex digits
    domain: int = 0
    namespace: str = ""  # "" for PX4's default "fmu/..." keys

    @property
    def key(self) -> str:
        return topic_key(self.direction, self.topic, self.type_name, self.hash, self.domain, self.namespace)


@dataclass(frozen=True)
class LivelinessToken:
    kind: str  # "MP" publisher, "MS" subscription, "NN" node, ...
    domain: int
    zid: str
    node: str
    namespace: str
    # for MP/MS: the data key's parts ("" for a node token)
    direction: str = ""
    topic: str = ""
    type_name: str = ""
    hash: str = ""
    qos: str = ""

    def topic_key(self) -> TopicKey:
        if self.kind not in ("MP", "MS"):
            raise BadKey(f"a {KINDS.get(self.kind, self.kind)} token has no topic")
        return TopicKey(self.direction, self.topic, self.type_name, self.hash, self.domain, self.namespace)


def _split_topic_path(parts: list[str], where: str) -> tuple[str, str, str]:
    """[..., 'fmu', 'out', 'vehicle_status'] -> (namespace, direction, topic)."""
    if len(parts) < 3 or parts[-3] != "fmu" or parts[-2] not in ("in", "out"):
        raise BadKey(f"{where}: not a PX4 fmu/in|out/<topic> path")
    topic = parts[-1]
    if not _TOPIC_RE.fullmatch(topic):
        raise BadKey(f"{where}: bad topic name {topic!r}")
    return "/".join(parts[:-3]), parts[-2], topic


def _parse_type(chunk: str, where: str) -> str:
    m = _TYPE_RE.fullmatch(chunk)
    if not m or m.group(1) != "px4_msgs":
        raise BadKey(f"{where}: type {chunk!r} is not px4_msgs::msg::dds_::<Type>_")
    return m.group(2)


def _parse_hash(chunk: str, where: str) -> str:
    m = _HASH_RE.fullmatch(chunk)
    if not m:
        raise BadKey(f"{where}: {chunk!r} is not RIHS01_<64 lowercase hex digits>")
    return m.group(1)


def parse_key(key: str) -> TopicKey:
    """``0/fmu/out/vehicle_status/px4_msgs::msg::dds_::VehicleStatus_/RIHS01_<hash>`` -> TopicKey."""
    if not isinstance(key, str):
        raise BadKey(f"key must be a str, not {type(key).__name__}")
    parts = str(key).split("/")
    if len(parts) < 6 or not parts[0].isdigit():
        raise BadKey(f"{key!r}: expected <domain>/[<ns>/]fmu/<in|out>/<topic>/<type>/<hash>")
    namespace, direction, topic = _split_topic_path(parts[1:-2], key)
    return TopicKey(direction, topic, _parse_type(parts[-2], key), _parse_hash(parts[-1], key),
                    int(parts[0]), namespace)


def parse_liveliness(token: str) -> LivelinessToken:
    """An rmw_zenoh liveliness token (``@ros2_lv/...``) -> LivelinessToken."""
    if not isinstance(token, str):
        raise BadKey(f"token must be a str, not {type(token).__name__}")
    parts = token.split("/")
    if len(parts) < 9 or parts[0] != "@ros2_lv" or not parts[1].isdigit():
        raise BadKey(f"{token!r}: not an @ros2_lv/<domain>/<zid>/<nid>/<eid>/<kind>/... token")
    kind = parts[5]
    namespace = "" if parts[7] == "%" else parts[7].replace("%", "/").strip("/")
    base = {"kind": kind, "domain": int(parts[1]), "zid": parts[2], "node": parts[8], "namespace": namespace}
    if kind not in ("MP", "MS"):
        return LivelinessToken(**base)
    if len(parts) < 12:
        raise BadKey(f"{token!r}: a {KINDS[kind]} token needs topic, type and hash")
    topic_parts = [p for p in parts[9].split("%") if p]
    ns, direction, topic = _split_topic_path(topic_parts, token)
    return LivelinessToken(**{**base, "namespace": ns or namespace}, direction=direction, topic=topic,
                           type_name=_parse_type(parts[10], token), hash=_parse_hash(parts[11], token),
                           qos="/".join(parts[12:]))


def topic_key(direction: str, topic: str, type_name: str, hash: str, domain: int = 0, namespace: str = "") -> str:
    if direction not in ("in", "out"):
        raise BadKey(f"direction must be 'in' or 'out', not {direction!r}")
    if not _TOPIC_RE.fullmatch(topic):
        raise BadKey(f"bad topic name {topic!r}")
    _parse_hash(HASH_PREFIX + hash, "hash")
    _parse_type(f"{TYPE_PREFIX}{type_name}_", "type")
    ns = f"{namespace.strip('/')}/" if namespace.strip("/") else ""
    return f"{domain}/{ns}fmu/{direction}/{topic}/{TYPE_PREFIX}{type_name}_/{HASH_PREFIX}{hash}"


def in_key(topic: str, type_name: str, hash: str, domain: int = 0, namespace: str = "") -> str:
    """The key PX4 subscribes for ``topic``: publish our samples here."""
    return topic_key("in", topic, type_name, hash, domain, namespace)


def out_key(topic: str, type_name: str, hash: str, domain: int = 0, namespace: str = "") -> str:
    return topic_key("out", topic, type_name, hash, domain, namespace)


def out_selector(topic: str = "*", domain: int = 0, namespace: str = "") -> str:
    """A key expression matching PX4's out-key(s) of ``topic`` whatever the type hash."""
    ns = f"{namespace.strip('/')}/" if namespace.strip("/") else ""
    return f"{domain}/{ns}fmu/out/{topic}/*/*"


@dataclass(frozen=True)
class Attachment:
    sequence: int
    timestamp: int  # PX4: hrt_absolute_time() in microseconds at publication
    gid: bytes  # 16 bytes


def parse_attachment(data: bytes | bytearray | memoryview) -> Attachment:
    try:
        raw = bytes(data)
    except TypeError:
        raise BadKey(f"attachment is {type(data).__name__}, not bytes") from None
    if len(raw) < _ATTACHMENT.size:
        raise BadKey(f"attachment of {len(raw)} bytes, at least {_ATTACHMENT.size + 1} expected")
    seq, ts, n = _ATTACHMENT.unpack_from(raw)
    gid = raw[_ATTACHMENT.size:_ATTACHMENT.size + n]
    if len(gid) != n:
        raise BadKey(f"attachment GID of {len(gid)} bytes, {n} announced")
    return Attachment(seq, ts, gid)


def build_attachment(sequence: int, timestamp: int, gid: bytes) -> bytes:
    if len(gid) > 255:
        raise BadKey("GID longer than 255 bytes")
    return _ATTACHMENT.pack(sequence, timestamp, len(gid)) + bytes(gid)
