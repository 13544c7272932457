"""The unit tier flies nothing and starts no PX4, whatever the environment says: the variable
that points the real-PX4 tests at a PX4 build is removed for every unit test."""

from __future__ import annotations

import pytest

from services.px4.sitl import ENV_VAR


@pytest.fixture(autouse=True)
def _no_px4(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(ENV_VAR, raising=False)
