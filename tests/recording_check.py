"""A recording read as a strict JSON reader (JavaScript's JSON.parse, Foxglove) reads it: every
schema and every message strict RFC 8259 JSON (no NaN, no Infinity), every message valid against
its channel's JSON Schema (the ``jsonschema`` library, draft 2020-12)."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
from mcap.reader import make_reader


def _refuse(name: str) -> None:
    raise ValueError(f"{name} is not JSON (RFC 8259)")


def strict_loads(data: bytes | str) -> object:
    return json.loads(data, parse_constant=_refuse)


def validate_recording(path: Path) -> dict[str, int]:
    """Messages checked per schema name; raises on the first one that is not strict JSON or not
    valid against its schema (naming the channel and the message's sequence number)."""
    validators: dict[int, jsonschema.protocols.Validator] = {}
    counts: dict[str, int] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema in reader.get_summary().schemas.values():
            doc = strict_loads(schema.data)
            jsonschema.Draft202012Validator.check_schema(doc)
            validators[schema.id] = jsonschema.Draft202012Validator(doc)
        for schema, channel, message in reader.iter_messages():
            try:
                validators[schema.id].validate(strict_loads(message.data))
            except (ValueError, jsonschema.ValidationError) as exc:
                raise AssertionError(f"{channel.topic} message {message.sequence}: {exc}") from None
            counts[schema.name] = counts.get(schema.name, 0) + 1
    return counts
