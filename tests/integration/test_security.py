"""Each owned key is heard only from its owner, and each vehicle's keys only from that vehicle's
identities, over real Zenoh links with the deployment's certificates and the access-control
policy: on a peer mesh (each node enforces) and through a real `flightstack router` process (the
router enforces for two vehicles)."""

from __future__ import annotations

import sys
import time

import pytest
import zenoh

from harness.processes import ServiceProcess, free_port_base, stack_env, wait_until
from schemas import keys
from schemas.codec import encode
from schemas.messages import AttitudeSetpoint, VehicleCommandRequest, VehicleCommandResult
from services.runtime import Service, build_config, security
from services.runtime.service import now_us

OWNED = [t for t in keys.TOPICS if t.name in security.OWNERS and t.kind != "query"]
COMMAND_KEYS = (keys.VEHICLE_COMMAND, keys.OPERATOR_COMMAND)


def _attack(sessions: dict[str, zenoh.Session], bridges: dict[str, zenoh.Session], listener: zenoh.Session,
            vehicles: tuple[str, ...]) -> tuple[dict, dict]:
    """Every identity publishes its name on every owned key of every vehicle and asks both command
    keys of every vehicle: (who was heard on each (vehicle, key), who got an answer to each)."""
    heard: dict[tuple[str, str], set[str]] = {(v, t.name): set() for v in vehicles for t in OWNED}
    asked: dict[tuple[str, str], set[str]] = {(v, t.name): set() for v in vehicles for t in COMMAND_KEYS}
    declared = []
    try:
        for v in vehicles:
            for t in OWNED:
                declared.append(listener.declare_subscriber(
                    t.key(v), lambda smp, k=(v, t.name): heard[k].add(smp.payload.to_string())))
            for t in COMMAND_KEYS:
                declared.append(bridges[v].declare_queryable(t.key(v), lambda q, n=t.name: q.reply(q.key_expr, n)))
        time.sleep(2.0)
        for name, s in sessions.items():
            for v in vehicles:
                for t in OWNED:
                    s.put(t.key(v), name)
                for t in COMMAND_KEYS:
                    if any(r.ok is not None for r in s.get(t.key(v), timeout=1.0)):
                        asked[(v, t.name)].add(name)
        time.sleep(0.5)
    finally:
        for d in declared:
            d.undeclare()
    return heard, asked


def _expected_owners(role_owners: tuple[str, ...], vehicle: str) -> set[str]:
    return {security.identity(r, vehicle) for r in role_owners}


def test_each_owned_key_is_heard_only_from_its_owner_over_real_zenoh_links(tmp_path):
    """A peer mesh of vehicle 1 with the certificates of a two-vehicle deployment: every identity
    (vehicle 2's too) publishes on every owned key and asks both command keys; a listener hears
    each key from vehicle 1's owner alone."""
    folder = security.create(tmp_path / "c", vehicles=("1", "2"))
    env = {"FLIGHTSTACK_CREDENTIALS": str(folder), "FLIGHTSTACK_ZENOH_PORT_BASE": str(free_port_base())}

    def open_as(name: str, identity: str) -> zenoh.Session:
        return zenoh.open(zenoh.Config.from_json5(
            build_config(name, env=dict(env, FLIGHTSTACK_IDENTITY=identity)).zenoh_json()))

    # vehicle 1's services on their own mesh ports; every other identity joins as a tool does
    sessions = {name: open_as(security.role_of(name) if security.vehicle_of(name) == "1" else "tool", name)
                for name in security.identities(("1", "2"))}
    listener = open_as("listener", "observer")
    try:
        heard, asked = _attack(sessions, {"1": sessions["px4_bridge.1"]}, listener, ("1",))
    finally:
        for s in (*sessions.values(), listener):
            s.close()
    for t in OWNED:
        assert heard[("1", t.name)] == _expected_owners(security.OWNERS[t.name], "1"), t.name
    for name, askers in security.COMMAND_ASKERS.items():
        # the bridge answers its own queries locally; every other asker is the policy's
        assert asked[("1", name)] - {"px4_bridge.1"} == _expected_owners(askers, "1"), name


@pytest.mark.timeout(120)
def test_through_one_router_each_vehicle_s_identities_reach_their_own_vehicle_alone(tmp_path):
    """Two vehicles through a real router process: every identity of either vehicle publishes on
    every owned key of both and asks both vehicles' commands; each vehicle's keys are heard from
    that vehicle's owner alone (vehicle 1's controller publishes nothing on vehicle 2 and asks it
    nothing, and back), the operator asks both."""
    folder = security.create(tmp_path / "c", vehicles=("1", "2"))
    base = free_port_base()
    router_ep = f"tls/127.0.0.1:{base + 8}"
    router = ServiceProcess([sys.executable, "-m", "services.cli", "router", "--listen", router_ep,
                             "--credentials", str(folder)], stack_env(base), "router")
    sessions: dict[str, zenoh.Session] = {}
    listener = None
    try:
        wait_until(lambda: "router: started" in router.output() or router.proc.poll() is not None, 20, "the router")
        assert router.proc.poll() is None, router.output()

        def open_as(identity: str) -> zenoh.Session:
            env = {"FLIGHTSTACK_CREDENTIALS": str(folder), "FLIGHTSTACK_IDENTITY": identity,
                   "FLIGHTSTACK_ZENOH_MODE": "client", "FLIGHTSTACK_ZENOH_CONNECT": router_ep,
                   "FLIGHTSTACK_ZENOH_LISTEN": "none"}
            return zenoh.open(zenoh.Config.from_json5(build_config("tool", env=env).zenoh_json()))

        sessions = {name: open_as(name) for name in security.identities(("1", "2"))}
        listener = open_as("observer")
        heard, asked = _attack(sessions, {v: sessions[f"px4_bridge.{v}"] for v in "12"}, listener, ("1", "2"))
    finally:
        for s in (*sessions.values(), *([listener] if listener else [])):
            s.close()
        assert router.stop() == 0, router.output()[-2000:]
    for v in "12":
        for t in OWNED:
            assert heard[(v, t.name)] == _expected_owners(security.OWNERS[t.name], v), (v, t.name)
        for name, askers in security.COMMAND_ASKERS.items():
            own_bridge = f"px4_bridge.{v}"  # a session hears its own queryable without the router
            assert asked[(v, name)] - {own_bridge} == _expected_owners(askers, v), (v, name)


def test_a_wildcard_put_or_query_is_refused_and_counted_by_the_service_it_reaches(tmp_path):
    """A deny of uav/1/cmd/attitude_setpoint does not cover a put on uav/1/** (Zenoh judges a
    message by its own key), so the estimator's certificate could speak for the controller with
    one: the services refuse every sample, query and token on a wildcard key, and count it."""
    folder = security.create(tmp_path / "c")
    env = {"FLIGHTSTACK_CREDENTIALS": str(folder), "FLIGHTSTACK_ZENOH_PORT_BASE": str(free_port_base())}
    got: list[str] = []
    answered: list[str] = []
    alive: list[str] = []
    with Service("px4_bridge", build_config("px4_bridge", env=env)) as bridge:
        bridge.subscribe(keys.ATTITUDE_SETPOINT, lambda msg, k: got.append(k), with_key=True)
        bridge.queryable(keys.OPERATOR_COMMAND, lambda req: answered.append(req.command)
                         or VehicleCommandResult(t_us=now_us(), command=req.command, ok=False))
        bridge.watch_liveliness(lambda name, up: alive.append(name))
        intruder = zenoh.open(zenoh.Config.from_json5(
            build_config("estimator", env=env).zenoh_json()))  # the estimator's own certificate
        try:
            time.sleep(2.0)
            sp = encode(AttitudeSetpoint(t_us=now_us(), seq=1, pub_us=now_us(), q_wxyz=(1.0, 0.0, 0.0, 0.0),
                                         thrust=0.0))
            wildcards = ["uav/1/**", "uav/*/cmd/attitude_setpoint", "uav/1/cmd/attitude_set$*", "uav/**"]
            for k in wildcards:
                intruder.put(k, sp)
            intruder.put(keys.ATTITUDE_SETPOINT.key("1"), sp)  # the controller's key itself: the policy's
            token = intruder.liveliness().declare_token("uav/1/alive/**")
            req = encode(VehicleCommandRequest(command="disarm", force=True, in_air=True, pub_us=now_us()))
            errors = [r.err.payload.to_string() for r in intruder.get("uav/1/cmd/*", payload=req, timeout=2.0)
                      if r.err is not None]
            time.sleep(1.0)
            token.undeclare()
        finally:
            intruder.close()
        rejected = dict(bridge.rejected)
    assert got == [] and answered == [], (got, answered)
    assert "px4_bridge" in alive and "**" not in alive, alive  # the bridge's own token seen, the wildcard not
    assert any("must name uav/1/cmd/operator_command itself" in e for e in errors), errors
    # within the estimator's vehicle the policy lets a wildcard through, and the bridge counts it;
    # beyond it (uav/**, uav/*/...) the policy itself refuses it: nothing arrives to count
    for k in ["uav/1/**", "uav/1/cmd/attitude_set$*", "uav/1/cmd/*"]:
        assert rejected.get(k) == 1, (k, rejected)
    assert rejected.get("uav/1/alive/**") == 2, rejected  # the token, and its undeclaring
    assert not rejected.get("uav/**") and not rejected.get("uav/*/cmd/attitude_setpoint"), rejected
