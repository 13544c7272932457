"""The Foxglove layout (services/recorder/foxglove.py): every plotted path is a field of its
channel's JSON Schema, as the recorder writes it, and the shipped file is the generated one.
tests/flight/test_stack_flight.py checks that a real flight's recording fills every plot."""

from __future__ import annotations

import json

import pytest

from harness.processes import ROOT
from schemas import keys
from schemas.jsonschema import json_schema
from services.cli import tools
from services.recorder import foxglove
from tests.support.recording_check import split_message_path

SHIPPED = ROOT / "docs" / "foxglove" / "flight-layout.json"


def _resolve(doc: dict, node: dict) -> dict:
    while "$ref" in node:
        node = doc["$defs"][node["$ref"].rsplit("/", 1)[1]]
    return node


def _leaf_types(doc: dict, parts: list[str | int]) -> set[str]:
    """The JSON types a path may end on in a schema; raises KeyError naming a missing field."""
    node = _resolve(doc, doc)
    for part in parts:
        node = _resolve(doc, node)
        if "anyOf" in node:  # an optional struct: the non-null branch
            node = _resolve(doc, next(n for n in node["anyOf"] if n.get("type") != "null"))
        if isinstance(part, int):
            node = node["prefixItems"][part] if "prefixItems" in node else node["items"]
        elif "properties" in node:
            if part not in node["properties"]:
                raise KeyError(f"no field {part!r} (fields: {', '.join(sorted(node['properties']))})")
            node = node["properties"][part]
        else:
            node = node["additionalProperties"]  # a dict: any key (the loop's hops)
    node = _resolve(doc, node)
    types = node.get("type", [])
    if "anyOf" in node:
        types = []
        for n in node["anyOf"]:
            types += [n["type"]] if isinstance(n.get("type"), str) else n.get("type", [])
    return {types} if isinstance(types, str) else set(types)


def test_every_plotted_path_is_a_field_of_its_channel_schema():
    by_key = {t.key("1"): t for t in keys.TOPICS if t.kind == "pub/sub" and "*" not in t.suffix}
    doc = foxglove.layout("1")
    plotted = 0
    for panel_id, config in doc["configById"].items():
        for p in config["paths"]:
            topic, parts, modifier = split_message_path(p["value"])
            assert topic in by_key, f"{p['value']}: {topic} is not a key the recorder records"
            types = _leaf_types(json_schema(by_key[topic].schema), parts)
            if panel_id.startswith("Plot!"):
                assert types & {"number", "integer"}, f"{p['value']} is not a number: {types}"
                plotted += 1
            else:
                assert types & {"string", "boolean"}, f"{p['value']}: {types}"
            assert modifier in ("", "@negative", "@rad2deg")
    assert plotted >= 15


def test_every_pilot_plot_is_there():
    titles = " | ".join(c["title"] for c in foxglove.layout("1")["configById"].values())
    for wanted in ("Altitude", "Vertical speed", "Thrust", "mode", "phase", "latency"):
        assert wanted in titles


def test_shipped_layout_is_the_generated_one():
    assert json.loads(SHIPPED.read_text()) == foxglove.layout("1"), \
        "regenerate: flightstack layout --output docs/foxglove/flight-layout.json"


def test_layout_for_another_vehicle_reads_its_keys(tmp_path, capsys):
    assert tools.main("layout", ["--vehicle", "uav7", "--output", str(tmp_path / "l.json")]) == 0
    doc = json.loads((tmp_path / "l.json").read_text())
    values = [p["value"] for c in doc["configById"].values() for p in c["paths"]]
    assert values and all(v.startswith("uav/uav7/") for v in values)


def test_layout_refuses_a_vehicle_id_that_is_not_a_key_segment(capsys):
    with pytest.raises(SystemExit) as exc:
        tools.main("layout", ["--vehicle", "a/b"])
    assert exc.value.code == 2
    assert "must match" in capsys.readouterr().err
