"""Stream-rate requests and SIH's ground origin (mavlink/streams.py) on their ports. Pure."""

from __future__ import annotations

from services.px4_bridge.mavlink import streams
from tests.support.builders import command_outcome as _outcome


class _Truth:
    def __init__(self):
        self.origin = None

    def set_origin(self, *v, source):
        self.origin = (v, source)

    def fallback_origin(self):
        self.origin = "first sample"


def test_stream_requests_count_what_px4_accepted_and_stop_when_told():
    asked = []

    def run(spec):
        asked.append(spec.what)
        return _outcome(ok=len(asked) != 2, message="refused")

    r = streams.request_streams(((31, "A", 50.0), (32, "B", 10.0), (33, "C", 0.0), (34, "D", 5.0)), run, lambda: True)
    assert r.accepted == 2 and r.failed == [("B", "refused")] and len(asked) == 3  # C (0 Hz) left alone
    assert streams.request_streams(((31, "A", 50.0),), run, lambda: False).accepted == 0


def test_sih_origin_from_its_parameters_or_the_first_sample():
    t = _Truth()
    streams.fetch_truth_origin(t, lambda spec: _outcome(value=47.0), attempts=1, param_types={})
    assert t.origin == ((47.0, 47.0, 47.0), "SIH_LOC_LAT0/LON0/H0")
    t = _Truth()
    streams.fetch_truth_origin(t, lambda spec: _outcome(ok=False), attempts=1, param_types={})
    assert t.origin == "first sample"
