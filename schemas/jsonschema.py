"""JSON Schemas generated from the Structs (the recorder stores them beside each channel).

Strict JSON (RFC 8259) throughout: JSON has no NaN or infinity, so a float that is not finite
(NaN is how a message says "no value": a temperature PX4 did not send, an innovation not fused) is
written ``null``, msgspec's JSON encoding. Every ``"type": "number"`` is therefore
``["number", "null"]`` and a non-finite default is ``null``; the schema says so in
``x-nonfinite-number`` (readers: services/recorder/mcap_sink.py reads a null float back as NaN).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import msgspec

from schemas.messages import ALL_MESSAGES, SCHEMA_VERSION, Message

NONFINITE_NOTE = ("JSON has no NaN or infinity: a number that is not finite (NaN: no value) is written null, "
                  "so every number may be null")


def _strict(node: Any) -> Any:
    """Numbers nullable, non-finite defaults null (in place, recursively)."""
    if isinstance(node, dict):
        if node.get("type") == "number":
            node["type"] = ["number", "null"]
        if isinstance(node.get("default"), float) and not math.isfinite(node["default"]):
            node["default"] = None
        for v in node.values():
            _strict(v)
    elif isinstance(node, list):
        for v in node:
            _strict(v)
    return node


def json_schema(schema: type[Message]) -> dict:
    """A self-contained JSON Schema (draft 2020-12) for one message type, strict JSON."""
    doc = _strict(msgspec.json.schema(schema))
    doc["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    doc["title"] = schema.__name__
    doc["x-schema-version"] = SCHEMA_VERSION
    doc["x-nonfinite-number"] = NONFINITE_NOTE
    return doc


def dumps(doc: dict, **json_kw: Any) -> str:
    """Strict JSON text of a schema (raises ValueError should a NaN or infinity remain)."""
    return json.dumps(doc, allow_nan=False, **json_kw)


def write_all(folder: Path) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for schema in ALL_MESSAGES:
        path = folder / f"{schema.__name__}.json"
        path.write_text(dumps(json_schema(schema), indent=2, sort_keys=True) + "\n")
        paths.append(path)
    return paths
