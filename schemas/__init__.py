"""The contract between the stack's processes: message Structs, key expressions, codec."""

from schemas.codec import DecodeError, decode, encode
from schemas.messages import ALL_MESSAGES, SCHEMA_VERSION

__all__ = ["ALL_MESSAGES", "SCHEMA_VERSION", "DecodeError", "decode", "encode"]
