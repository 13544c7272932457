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


def split_message_path(path: str) -> tuple[str, list[str | int], str]:
    """A Foxglove message path ``topic.a.b[2].@modifier`` as (topic, [a, b, 2], modifier)."""
    topic, _, rest = path.partition(".")
    parts: list[str | int] = []
    modifier = ""
    for token in rest.split("."):
        if token.startswith("@"):
            modifier = token
            continue
        name, _, index = token.partition("[")
        parts.append(name)
        if index:
            parts.append(int(index.rstrip("]")))
    return topic, parts, modifier


def value_at(message: object, parts: list[str | int]) -> object:
    for part in parts:
        if isinstance(part, int):
            if not isinstance(message, list) or part >= len(message):
                return None
        elif not isinstance(message, dict):
            return None
        message = message[part] if isinstance(part, int) else message.get(part)
    return message


def layout_values(path: Path, layout: dict) -> dict[str, int]:
    """For each message path of a Foxglove layout, how many messages of the recording give it a
    value to draw (a number for plots; a string, bool or number for state panels)."""
    wanted: dict[str, tuple[str, list[str | int], tuple[type, ...]]] = {}
    for panel_id, config in layout["configById"].items():
        kinds = (int, float) if panel_id.startswith("Plot!") else (str, bool, int, float)
        for p in config["paths"]:
            topic, parts, _ = split_message_path(p["value"])
            wanted[p["value"]] = (topic, parts, kinds)
    counts = dict.fromkeys(wanted, 0)
    topics = {t for t, _, _ in wanted.values()}
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(topics=list(topics)):
            doc = strict_loads(message.data)
            for value, (topic, parts, kinds) in wanted.items():
                if topic == channel.topic:
                    v = value_at(doc, parts)
                    counts[value] += isinstance(v, kinds) and not (isinstance(v, bool) and kinds[0] is int)
    return counts


def read_mcap(path: Path) -> tuple[object, list[tuple[str, str, object]]]:
    """A recording's summary and its messages as (topic, schema name, decoded JSON)."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        msgs = [(ch.topic, sch.name, json.loads(m.data)) for sch, ch, m in reader.iter_messages()]
    return summary, msgs
