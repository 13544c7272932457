"""JSON Schemas generated from the Structs (the recorder stores them beside each channel)."""

from __future__ import annotations

import json
from pathlib import Path

import msgspec

from schemas.messages import ALL_MESSAGES, SCHEMA_VERSION, Message


def json_schema(schema: type[Message]) -> dict:
    """A self-contained JSON Schema (draft 2020-12) for one message type."""
    doc = msgspec.json.schema(schema)
    doc["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    doc["title"] = schema.__name__
    doc["x-schema-version"] = SCHEMA_VERSION
    return doc


def write_all(folder: Path) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for schema in ALL_MESSAGES:
        path = folder / f"{schema.__name__}.json"
        path.write_text(json.dumps(json_schema(schema), indent=2, sort_keys=True) + "\n")
        paths.append(path)
    return paths
