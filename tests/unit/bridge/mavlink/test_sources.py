"""Which of two MAVLink streams of one quantity is published (mavlink/sources.py)."""

from __future__ import annotations

import pytest


def test_the_fallback_stream_only_after_the_preferred_one_fell_silent():
    from services.px4_bridge.mavlink.sources import PreferredSource

    s = PreferredSource(fallback_after_s=1.0)
    assert s.take_fallback(0.0)  # nothing preferred heard yet: the fallback flows
    assert s.take_preferred(0.5)
    assert not s.take_fallback(1.2)
    assert s.take_fallback(1.6)  # silent for more than 1 s
    assert s.take_preferred(1.7) and not s.take_fallback(1.8)


@pytest.mark.parametrize(("mode", "preferred", "fallback"), [("preferred", True, False), ("fallback", False, True)])
def test_a_forced_source_is_the_only_one(mode, preferred, fallback):
    from services.px4_bridge.mavlink.sources import PreferredSource

    s = PreferredSource(fallback_after_s=1.0, mode=mode)
    assert s.take_preferred(0.0) is preferred and s.preferred_wanted is preferred
    assert s.take_fallback(10.0) is fallback


def test_an_unknown_source_mode_is_refused():
    from services.px4_bridge.mavlink.sources import PreferredSource

    with pytest.raises(ValueError, match="source mode 'both'"):
        PreferredSource(1.0, mode="both")
