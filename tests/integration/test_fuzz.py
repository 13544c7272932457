"""Fuzz for real, at the bridge's two PX4 links: thousands of seeded MAVLink datagrams from PX4's
own address (random bytes, well-formed frames of every message with random and extreme field
values, corrupted and cut frames) and thousands of CDR samples on PX4's uORB keys, each into the
bridge as a real process. Nothing crashes; every datagram and every sample is counted; everything
the bridge publishes still decodes under its key's schema; the link carries on afterwards.
The same on every Zenoh key of a flying stack: tests/flight/test_fuzz.py.
"""

from __future__ import annotations

import random
import threading
import time

import pytest

from harness.processes import Collector, ServiceProcess, client, free_port_base, free_udp_port, stack_env, wait_until
from harness.px4_peer import Px4Peer
from harness.uorb_peer import UorbPeer
from schemas import keys
from services.px4 import mavlink as mav
from services.px4_bridge.uorb.inbound import TOPICS as UORB_TOPICS
from services.runtime.config import UORB_PORT_OFFSET
from tests.support import fuzz
from tests.support.fuzz import Published

SEED = 20261225
MAVLINK_CASES = 5000
CDR_CASES_PER_TOPIC = 1000


def _health(c: Collector) -> dict[str, float]:
    h = c.snapshot()
    return h[-1].counters if h else {}


def _settled(c: Collector, counter: str, timeout_s: float = 10.0) -> float:
    """``counter`` once two health messages in a row (1 Hz) agree on it."""
    deadline = time.monotonic() + timeout_s
    n = len(c)
    while time.monotonic() < deadline:
        h = c.snapshot()
        if len(h) >= n + 2 and h[-1].counters.get(counter) == h[-2].counters.get(counter):
            return h[-1].counters[counter]
        time.sleep(0.05)
    raise AssertionError(f"{counter} never settled in {timeout_s:.0f} s")


def _peer_sent(peer: Px4Peer) -> int:
    with peer.lock:
        return sum(peer.sent_counts.values()) + peer.undecoded_sent


@pytest.mark.timeout(300)
def test_thousands_of_random_mavlink_datagrams_from_px4s_address_are_each_counted_and_crash_nothing():
    base = free_port_base()
    port = free_udp_port()
    bridge = ServiceProcess.module("services.px4_bridge", "--mavlink", f"udpin:127.0.0.1:{port}",
                                   env=stack_env(base))
    peer = Px4Peer(port).start()
    try:
        with client(base) as c:
            health, imu, published = Collector(), Collector(), Published()
            c.subscribe(keys.SERVICE_STATUS, health, key=keys.health_key("1", "px4_bridge"))
            c.subscribe(keys.IMU, imu)
            c.subscribe_raw("uav/1/**", published)
            wait_until(lambda: len(imu) > 20, 20, "IMU from the scripted PX4")
            # counted from here (the peer's first datagrams may have come before the bridge listened)
            peer.paused = True
            rx0, sent0 = _settled(health, "rx_datagrams"), _peer_sent(peer)
            peer.paused = False
            rng = random.Random(SEED)
            enc = mav.MAVLink(None, peer.sysid, 1)  # PX4's system and autopilot component, its own sequence
            handled = [mav.MSG_HEARTBEAT, mav.MSG_HIGHRES_IMU, mav.MSG_LOCAL_POSITION_NED, mav.MSG_ATTITUDE_QUATERNION,
                       mav.MSG_ATTITUDE, mav.MSG_ALTITUDE, mav.MSG_EXTENDED_SYS_STATE, mav.MSG_SYS_STATUS,
                       mav.MSG_STATUSTEXT, mav.MSG_COMMAND_ACK, mav.MSG_PARAM_VALUE, mav.MSG_TIMESYNC,
                       mav.MSG_ODOMETRY, mav.MSG_GPS_RAW_INT, mav.MSG_HIL_STATE_QUATERNION]
            cases = fuzz.mavlink_frames(rng, enc, mav.mavlink, handled, MAVLINK_CASES)
            kinds = {k for k, _ in cases}
            assert kinds == {"random_bytes", "start_byte_junk", "well_formed", "corrupted", "cut"}, kinds
            for i, (_kind, frame) in enumerate(cases):
                peer.io.send(frame)
                if i % 50 == 49:
                    time.sleep(0.005)  # ~10k datagrams/s with the peer's own stream: no socket overflow
            n_imu = len(imu)
            # the link carries on: PX4's own stream still arrives typed after the fuzz
            wait_until(lambda: len(imu) > n_imu + 50, 20, "IMU after the fuzz")
            assert bridge.alive(), bridge.output()[-3000:]
            # every datagram counted: the peer's own and the fuzz's (the peer paused, counters settled)
            peer.paused = True
            rx = _settled(health, "rx_datagrams")
            sent = _peer_sent(peer) - sent0 + len(cases)
            assert rx - rx0 == sent, f"the bridge counted {rx - rx0:.0f} of {sent} datagrams (the peer's, the fuzz's)"
            counts = _health(health)
            assert counts.get("handler_errors", 0) == 0 and counts.get("loop_errors", 0) == 0, counts
            assert counts["parse_errors"] > 0 and counts["seq_gaps"] > 0, counts
            bad = published.undecodable()
            assert bad == [], bad[:10]
            out = bridge.output()
            assert "Traceback" not in out and " ERROR " not in out, out[-3000:]  # nothing raised anywhere
            assert counts["non_finite_dropped"] > 0, counts  # attitudes with NaN or inf: dropped, counted
            print(f"\nMAVLink fuzz: {len(cases)} datagrams, all counted; parse errors "
                  f"{counts['parse_errors']:.0f}, published {len(published.samples)} samples, all valid")
    finally:
        peer.stop()
        bridge.stop()


def _try_peer(locator: str) -> UorbPeer | None:
    try:
        return UorbPeer(locator)
    except Exception:
        return None


@pytest.mark.timeout(300)
def test_thousands_of_random_cdr_samples_on_px4s_keys_are_each_counted_and_crash_nothing():
    base = free_port_base()
    locator = f"tcp/127.0.0.1:{base + UORB_PORT_OFFSET}"
    bridge = ServiceProcess.module("services.px4_bridge", "--uorb", locator, env=stack_env(base))
    peer = None
    try:
        peer = wait_until(lambda: _try_peer(locator), 20.0, "the bridge's uORB router")
        with client(base) as c:
            health, status, imu, published = Collector(), Collector(), Collector(), Published()
            c.subscribe(keys.SERVICE_STATUS, health, key=keys.health_key("1", "px4_bridge"))
            c.subscribe(keys.VEHICLE_STATUS, status)
            c.subscribe(keys.IMU, imu)
            c.subscribe_raw("uav/1/**", published)
            px4_us = 10_000_000
            own = 0  # the peer's own samples (status and IMU), counted like the fuzz's
            stop = threading.Event()

            def heartbeat() -> None:
                nonlocal px4_us, own
                while not stop.wait(0.1):
                    px4_us += 100_000
                    peer.status(px4_us)
                    peer.imu(px4_us)
                    own += 2

            beat = threading.Thread(target=heartbeat, daemon=True)
            beat.start()
            try:
                wait_until(lambda: len(imu) > 5, 20, "IMU from the scripted PX4")
                rng = random.Random(SEED)
                sent = 0
                for topic, type_name in UORB_TOPICS.items():
                    fields = {"timestamp": px4_us, **({"system_id": 2} if topic == "vehicle_status" else {})}
                    real = peer.registry.codec(type_name).encode(fields)
                    for _kind, payload in fuzz.cdr_samples(rng, real, CDR_CASES_PER_TOPIC):
                        peer.publish(topic, type_name, {}, raw=payload)
                        sent += 1
                        if sent % 50 == 0:
                            time.sleep(0.005)
                n_imu = len(imu)
                wait_until(lambda: len(imu) > n_imu + 5, 20, "IMU after the fuzz")
            finally:
                stop.set()
                beat.join(2)
            # every sample counted: decoded, or refused as malformed (the peer's own ones too)
            total = sent + own
            counts = wait_until(lambda: (h := _health(health)) and h.get("uorb_samples", 0) + h.get(
                "uorb_malformed", 0) == total and h, 10, f"uorb_samples + uorb_malformed == {total}")
            assert bridge.alive(), bridge.output()[-3000:]
            rejected = counts["uorb_malformed"]
            assert rejected > 0.3 * sent, counts
            assert counts.get("loop_errors", 0) == 0 and counts.get("callback_errors", 0) == 0, counts
            bad = published.undecodable()
            assert bad == [], bad[:10]
            out = bridge.output()
            assert "Traceback" not in out and " ERROR " not in out, out[-3000:]
            print(f"\nCDR fuzz: {sent} samples on {len(UORB_TOPICS)} topics, {rejected:.0f} refused and counted, "
                  f"published {len(published.samples)} samples, all valid")
    finally:
        if peer is not None:
            peer.close()
        bridge.stop()
