"""The uORB/CDR layer's exceptions: one base class, one subclass per way of failing, so a caller
can drop a bad sample (``except UorbError``) or tell the cases apart."""

from __future__ import annotations


class UorbError(ValueError):
    """Base class: anything this package refuses (a definition, a payload, a key, a value)."""


class MsgDefError(UorbError):
    """A .msg text this layer cannot lay out (syntax, strings/sequences, unknown nested type)."""


class UnknownType(UorbError):
    """No definition for that message type (or topic) in the registry."""


class BadEncapsulation(UorbError):
    """The 4-byte encapsulation header is missing or is not plain CDR (XCDR1, LE or BE)."""


class TruncatedPayload(UorbError):
    """The payload ends before the last field of the type."""


class HashMismatch(UorbError):
    """The RIHS01 hash a peer advertises differs from the one of our definition: the layouts differ."""


class EncodeError(UorbError):
    """A value that cannot be encoded: unknown field, wrong array length, out of range, wrong type."""


class BadKey(UorbError):
    """A key expression or liveliness token that is not of the expected PX4/rmw_zenoh form."""
