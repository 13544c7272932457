"""Tiers by directory: every test under ``tests/unit`` is marked ``unit``, under
``tests/integration`` ``integration``, under ``tests/flight`` ``flight`` (and ``px4`` for the
real-PX4 flights, ``tests/flight/test_px4_*.py``). A test file anywhere else is an error, so a
tier cannot be forgotten. Select with ``-m`` (``make test-unit`` is ``pytest tests/unit``)."""

from __future__ import annotations

from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent
TIERS = ("unit", "integration", "flight")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        rel = item.path.resolve().relative_to(TESTS)
        tier = rel.parts[0]
        if tier not in TIERS:
            raise pytest.UsageError(f"tests/{rel}: a test outside tests/unit, tests/integration and tests/flight")
        item.add_marker(tier)
        if tier == "flight" and rel.name.startswith("test_px4_"):
            item.add_marker("px4")
