"""uORB over Zenoh: PX4's message definitions, their RIHS01 type hashes, the XCDR1 codec and the
key/liveliness helpers of PX4's Zenoh module (rmw_zenoh style). Pure: no sessions, no sockets;
``probe`` is the one module that talks to a real PX4."""

from .codec import HEADER_LE, Codec, Registry
from .errors import (
    BadEncapsulation,
    BadKey,
    EncodeError,
    HashMismatch,
    MsgDefError,
    TruncatedPayload,
    UnknownType,
    UorbError,
)
from .keys import (
    Attachment,
    LivelinessToken,
    TopicKey,
    build_attachment,
    in_key,
    out_key,
    out_selector,
    parse_attachment,
    parse_key,
    parse_liveliness,
)
from .msgdef import Field, MsgDef, parse_msg, type_description, type_hash

__all__ = [
    "HEADER_LE",
    "Attachment",
    "BadEncapsulation",
    "BadKey",
    "Codec",
    "EncodeError",
    "Field",
    "HashMismatch",
    "LivelinessToken",
    "MsgDef",
    "MsgDefError",
    "Registry",
    "TopicKey",
    "TruncatedPayload",
    "UnknownType",
    "UorbError",
    "build_attachment",
    "in_key",
    "out_key",
    "out_selector",
    "parse_attachment",
    "parse_key",
    "parse_liveliness",
    "parse_msg",
    "type_description",
    "type_hash",
]
