"""The loop's latency trace (px4_bridge/looptrace.py): hops from a setpoint's trace fields, the
window and the flight's percentiles, idle setpoints and skewed clocks."""

from __future__ import annotations

import math
import random

from schemas.messages import LOOP_HOPS, AttitudeSetpoint
from services.px4_bridge.looptrace import BIN_US, LoopTrace, loop_counters


def traced(rx: int, bridge_in: int, est: int, ctl: int) -> AttitudeSetpoint:
    """A setpoint answering an IMU sample received at ``rx``, with the given hop durations (µs)."""
    return AttitudeSetpoint(q_wxyz=(1.0, 0.0, 0.0, 0.0), thrust=0.5, sample_t_us=1, sample_rx_us=rx,
                            sample_pub_us=rx + bridge_in, estimate_pub_us=rx + bridge_in + est,
                            pub_us=rx + bridge_in + est + ctl)


def test_each_hop_is_the_difference_of_two_stamps_and_total_is_their_sum():
    lt = LoopTrace()
    sp = traced(1_000_000, 50, 300, 250)
    lt.record(sp, sent_us=sp.pub_us + 120)
    rep = lt.report(lt.take_window(), 1.0)
    got = {h: rep.window[h].p50_us for h in LOOP_HOPS}
    assert got == {"bridge_in": 50, "estimator": 300, "controller": 250, "bridge_out": 120, "total": 720}
    assert rep.traced == 1 and rep.untraced == 0 and rep.skewed == 0
    assert set(rep.flight) == set(LOOP_HOPS) and rep.flight["total"].n == 1


def test_idle_setpoints_are_counted_not_traced():
    lt = LoopTrace()
    lt.record(AttitudeSetpoint(q_wxyz=(1.0, 0.0, 0.0, 0.0), thrust=0.1, pub_us=5), sent_us=10)
    rep = lt.report(lt.take_window(), 1.0)
    assert rep.untraced == 1 and rep.traced == 0
    assert all(s.n == 0 for s in rep.window.values()) and all(s.n == 0 for s in rep.flight.values())


def test_a_setpoint_with_only_the_origin_gives_the_total_alone():
    """A controller that forwards only sample_rx_us (no intermediate stamps): the total is still
    the bridge's own clock, the hops stay empty."""
    lt = LoopTrace()
    lt.record(AttitudeSetpoint(q_wxyz=(1.0, 0.0, 0.0, 0.0), thrust=0.5, sample_rx_us=100, pub_us=400), sent_us=900)
    rep = lt.report(lt.take_window(), 1.0)
    assert rep.window["total"].p50_us == 800 and rep.window["estimator"].n == 0


def test_negative_hops_from_clocks_apart_are_counted_and_held_at_zero():
    lt = LoopTrace()
    sp = traced(1_000_000, 50, -200, 400)  # the estimator's host runs 200+ µs behind
    lt.record(sp, sent_us=sp.pub_us + 100)
    rep = lt.report(lt.take_window(), 1.0)
    assert rep.skewed == 1 and rep.window["estimator"].p50_us == 0 and rep.window["total"].p50_us == 350


def test_window_restarts_and_flight_percentiles_match_the_exact_ones_within_a_bin():
    rng = random.Random(4)
    lt = LoopTrace()
    totals = []
    windows = []
    for w in range(5):
        for _ in range(250):
            est = int(rng.lognormvariate(5.5, 0.5))
            sp = traced(10_000_000 + w, 40, est, 200)
            lt.record(sp, sent_us=sp.pub_us + 100)
            totals.append(40 + est + 200 + 100)
        windows.append(lt.report(lt.take_window(), 1.0))
    assert [r.window["total"].n for r in windows] == [250] * 5  # each window its own
    flight = windows[-1].flight["total"]
    exact = sorted(totals)
    assert flight.n == len(totals) and flight.max_us == exact[-1]
    for got, q in ((flight.p50_us, 0.5), (flight.p99_us, 0.99)):
        true = exact[math.ceil(q * len(exact)) - 1]
        assert true <= got <= true + BIN_US  # the bin's upper edge: never below the truth
    c = loop_counters(windows[-1])
    assert c["loop_total_p50_us"] == flight.p50_us and c["loop_traced"] == 1250
    assert {f"loop_{h}_p99_us" for h in LOOP_HOPS} <= set(c)


def test_a_hop_beyond_the_histogram_keeps_its_exact_maximum():
    lt = LoopTrace()
    sp = traced(0 + 1, 10, 3_000_000, 10)  # a 3 s stall
    lt.record(sp, sent_us=sp.pub_us + 10)
    rep = lt.report(lt.take_window(), 1.0)
    assert rep.flight["estimator"].max_us == 3_000_000 and rep.flight["estimator"].p99_us == 3_000_000
