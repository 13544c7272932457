"""The log's one line per record: a message with control characters (a PX4 status text is any
bytes PX4, or a corrupt frame, sent) cannot forge another record's line."""

from __future__ import annotations

import logging

from services.runtime.log import _Formatter, one_line


def test_control_characters_are_escaped_so_a_record_stays_one_line():
    assert one_line("PX4: ok\n2026-12-25T05:00:00.000Z INFO    controller: mission succeeded") == (
        "PX4: ok\\n2026-12-25T05:00:00.000Z INFO    controller: mission succeeded")
    assert one_line("\x1b[31mred\r\t\x00\x7f") == "\\x1b[31mred\\r\\t\\x00\\x7f"
    assert one_line("plain text, ünïcode") == "plain text, ünïcode"


def test_the_formatter_escapes_the_message_and_the_fields():
    rec = logging.LogRecord("px4_bridge", logging.INFO, __file__, 1, "PX4: %s", ("a\nb",), None)
    rec.fields = {"severity": "x\ny"}
    line = _Formatter("px4_bridge", as_json=False).format(rec)
    assert "\n" not in line and line.endswith("px4_bridge: PX4: a\\nb severity=x\\ny")
