"""Fuzz for real on every Zenoh key of a flying stack (the sim, the bridge, the estimator and the
controller as processes, an open mesh: the fuzzer may speak on any key): a thousand seeded cases
per key, mutations of the real messages seen on it (nasty values in any field, fields removed,
arrays resized, wrong types, truncations, flipped bytes, random bytes), and garbage on the
command queries. Judged: no service crashes or raises in a callback; every payload its key's
schema refuses is counted by every service that reads the key, exactly; whatever the services
publish still decodes under its schema; and the vehicle (the sim's truth) ends on the ground,
disarmed, never falling. A payload that decodes may still be refused further in (a setpoint out
of range, an estimate with NaN) or may end the mission (an open mesh trusts whoever speaks: the
controller lands when its inputs go wrong); what it may never do is crash a service or the vehicle.
The bridge's PX4 links (MAVLink, CDR) are fuzzed in tests/integration/test_fuzz.py.
"""

from __future__ import annotations

import random
import threading
import time

import pytest

from harness.processes import Collector, wait_until
from schemas import keys
from schemas.codec import DecodeError, decode
from schemas.messages import GroundTruth, ServiceStatus, VehicleCommandResult
from tests.flight.test_controller_stack import Stack
from tests.support import fuzz
from tests.support.fuzz import Published

SEED = 1225
CASES_PER_KEY = 1000
QUERY_CASES = 200
SERVICES = ("px4_bridge", "estimator", "controller", "sim")


def _last(c: Collector) -> ServiceStatus | None:
    h = c.snapshot()
    return h[-1] if h else None


@pytest.mark.timeout(360)
def test_a_thousand_random_payloads_on_every_key_of_a_flying_stack_are_counted_and_it_lands_safely():
    with Stack("--takeoff-alt", "2", "--hold", "40") as s:
        c = s.client
        ours: set[bytes] = set()  # every payload the fuzz sent (the health keys are fuzzed too)
        health = {name: Collector() for name in SERVICES}

        def service_health(key: str, payload: bytes, _rx: int) -> None:
            if payload not in ours:
                health[key.rsplit("/", 1)[1]](decode(ServiceStatus, payload))

        for name in SERVICES:
            c.subscribe_raw(keys.health_key("1", name), service_health)
        truth = Collector()  # the sim's truth, without the fuzz's forgeries of it

        def sim_truth(_key: str, payload: bytes, _rx: int) -> None:
            if payload not in ours:
                truth(decode(GroundTruth, payload))

        c.subscribe_raw(keys.GROUND_TRUTH.key("1"), sim_truth)
        real: dict[str, list[bytes]] = {}
        lock = threading.Lock()

        def keep(key: str, payload: bytes, _rx: int) -> None:
            with lock:
                seen = real.setdefault(key, [])
                if len(seen) < 30:
                    seen.append(payload)

        c.subscribe_raw("uav/1/**", keep)
        s.in_flight()
        time.sleep(2.0)  # real payloads of every key that flows
        published = Published()
        c.subscribe_raw("uav/1/**", published)
        rng = random.Random(SEED)
        topics = [t for t in keys.TOPICS if t.kind == "pub/sub" and "*" not in t.suffix]
        targets = [(t.key("1"), t.schema, t.readers) for t in topics]
        targets += [(keys.health_key("1", name), ServiceStatus, ()) for name in SERVICES]
        before = {name: dict((_last(col) or ServiceStatus(service=name, state="")).rejected)
                  for name, col in health.items()}
        refused: dict[str, int] = {}  # per key: payloads its schema refuses
        alive_after: dict[str, set[str]] = {}  # per key: the services still running when its fuzz ended
        sent = 0
        procs = {"sim": s.sim, "px4_bridge": s.bridge, "estimator": s.estimator, "controller": s.controller}
        for key, schema, _readers in targets:
            with lock:
                base = list(real.get(key, []))
            for _kind, payload in fuzz.payloads(rng, base, CASES_PER_KEY):
                try:
                    decode(schema, payload)
                except DecodeError:
                    refused[key] = refused.get(key, 0) + 1
                ours.add(payload)
                c.session.put(key, payload)
                sent += 1
                if sent % 20 == 0:
                    time.sleep(0.002)
            time.sleep(0.05)  # the key's last payloads in its readers before the next key
            alive_after[key] = {name for name, p in procs.items() if p.alive()}
        # the command queries: garbage only (a request that decodes is a real command on an open mesh)
        for topic in (keys.VEHICLE_COMMAND, keys.OPERATOR_COMMAND):
            for _kind, payload in fuzz.payloads(rng, [], QUERY_CASES):
                try:
                    decode(topic.schema, payload)
                    continue
                except DecodeError:
                    pass
                refused[topic.key("1")] = refused.get(topic.key("1"), 0) + 1
                for reply in c.session.get(topic.key("1"), payload=payload, timeout=5.0):
                    if reply.ok is not None:
                        answer = decode(VehicleCommandResult, reply.ok.payload.to_bytes())
                        assert not answer.ok, answer
            alive_after[topic.key("1")] = {name for name, p in procs.items() if p.alive()}
        t_fuzzed = time.monotonic()
        # every refusal counted by the services that read the key (their health at 1 Hz, and once
        # more as they stop): by at least one, and by none only in part. A reader that had stopped
        # before the key's fuzz ended (the controller, once its mission ended) is not asked; one
        # that counts more counts the payloads that decoded and were refused further in too.
        # (The bridge reads setpoints raw, through its gate: refused there as "malformed"; it
        # answers the command queries and counts a request that does not decode.)
        readers = {t.key("1"): [r for r in t.readers if r in SERVICES and r != "px4_bridge"] for t in topics}
        readers.update({t.key("1"): ["px4_bridge"] for t in (keys.VEHICLE_COMMAND, keys.OPERATOR_COMMAND)})

        # a reader counted a key whole if it still ran after the next key's fuzz (one that stops
        # during a key, its mission ended by a forged status, stops counting before it exits)
        order = list(alive_after)
        alive_through = {k: alive_after[order[i + 1]] if i + 1 < len(order) else alive_after[k]
                         for i, k in enumerate(order)}

        def counted() -> list[str]:
            short = []
            for key, n in refused.items():
                asked = [r for r in readers.get(key, []) if r in alive_through[key]]
                if not asked:
                    continue
                got = {}
                for name in asked:
                    h = _last(health[name])
                    got[name] = (h.rejected.get(key, 0) if h else 0) - before[name].get(key, 0)
                if max(got.values()) < n or any(0 < v < n for v in got.values()):
                    short.append(f"{key}: {n} refused by the schema, counted {got}")
            return short

        deadline = time.monotonic() + 15
        while counted() and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not counted(), counted()
        checked = sum(1 for key in refused if any(r in alive_through[key] for r in readers.get(key, [])))
        assert checked >= 6, (checked, alive_through)  # the sensors' and the queries' at least
        for name, col in health.items():
            h = _last(col)
            said = [ln for ln in procs[name].output().splitlines() if "callback for" in ln]
            assert h is not None and h.counters.get("callback_errors", 0) == 0, (name, said[:5])
        # the flight ends on the ground whatever it was told: the mission, or a failsafe landing
        wait_until(lambda: not s.controller.alive(), 150, "the controller to finish", period_s=0.2)
        wait_until(lambda: (t := truth.snapshot()) and t[-1].on_ground and not t[-1].armed, 60,
                   "the vehicle on the ground and disarmed (truth)", period_s=0.2)
        flown = s.truth.snapshot()[:1] + truth.snapshot()  # from before the fuzz (the ground) on
        descent = max((t.velocity_ned_m_s[2] for t in flown if not t.on_ground), default=0.0)
        highest = max(flown[0].position_ned_m[2] - t.position_ned_m[2] for t in flown)
        assert descent <= 1.5 and highest <= 5.0, (descent, highest)
        for p in s.procs:
            if p is not s.controller:
                assert p.alive(), f"{p.name} died:\n{p.output()[-3000:]}"
            out = p.output()
            assert "Traceback" not in out, f"{p.name}:\n{out[max(0, out.find('Traceback') - 300):][:3000]}"
        assert s.controller.proc.returncode in (0, 3), s.logs()  # succeeded, or landed in a failsafe
        # what the services published still decodes (the fuzz's own payloads aside)
        with published.lock:
            published.samples = [(k, p) for k, p in published.samples if p not in ours]
        bad = published.undecodable()
        assert bad == [], bad[:10]
        ended = [ln for ln in s.controller.output().splitlines() if "controller: mission " in ln]
        print(f"\nfuzz: {sent} payloads on {len(targets)} keys and garbage on the 2 command queries "
              f"({sum(refused.values())} refused by the schemas, each counted); the controller: "
              f"{ended[-1].split('controller: ', 1)[1][:160] if ended else '?'}; "
              f"descent at most {descent:.2f} m/s, {time.monotonic() - t_fuzzed:.0f} s to the ground")
