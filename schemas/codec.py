"""msgpack on the wire. Decoding never raises anything but ``DecodeError``."""

from __future__ import annotations

from functools import cache
from typing import TypeVar

import msgspec

from schemas.messages import Message

T = TypeVar("T", bound=Message)

_encoder = msgspec.msgpack.Encoder()


class DecodeError(ValueError):
    """A payload that is not a valid message of the expected schema."""


def encode(msg: Message) -> bytes:
    return _encoder.encode(msg)


@cache
def _decoder(schema: type[T]) -> msgspec.msgpack.Decoder:
    return msgspec.msgpack.Decoder(schema)


def decode(schema: type[T], payload: bytes | bytearray | memoryview) -> T:
    try:
        return _decoder(schema).decode(payload)
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        raise DecodeError(f"{schema.__name__}: {exc}") from None
    except Exception as exc:  # anything else a corrupt payload can provoke
        raise DecodeError(f"{schema.__name__}: {type(exc).__name__}: {exc}") from None
