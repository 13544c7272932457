"""Each owned key is heard only from its owner, over real Zenoh links with the deployment's
certificates and the access-control policy."""

from __future__ import annotations

import time

import zenoh

from harness.processes import free_port_base
from schemas import keys
from services.runtime import build_config, security


def test_each_owned_key_is_heard_only_from_its_owner_over_real_zenoh_links(tmp_path):
    """Real sessions on loopback with the deployment's certificates: every identity publishes on
    every owned key and asks both command keys; a listener hears each key from its owner alone."""
    folder = security.create(tmp_path / "c")
    env = {"FLIGHTSTACK_CREDENTIALS": str(folder), "FLIGHTSTACK_ZENOH_PORT_BASE": str(free_port_base())}

    def open_as(name: str, identity: str | None = None) -> zenoh.Session:
        e = dict(env, **({"FLIGHTSTACK_IDENTITY": identity} if identity else {}))
        return zenoh.open(zenoh.Config.from_json5(build_config(name, env=e).zenoh_json()))

    owned = [t for t in keys.TOPICS if t.name in security.OWNERS and t.kind != "query"]
    sessions = {name: open_as(name if name in security.SERVICES else "tool", name) for name in security.IDENTITIES}
    listener = open_as("listener", "observer")
    heard: dict[str, set[str]] = {t.name: set() for t in owned}
    asked: dict[str, set[str]] = {keys.VEHICLE_COMMAND.name: set(), keys.OPERATOR_COMMAND.name: set()}
    declared = []
    try:
        for t in owned:
            declared.append(listener.declare_subscriber(
                t.key("1"), lambda smp, n=t.name: heard[n].add(smp.payload.to_string())))
        for t in (keys.VEHICLE_COMMAND, keys.OPERATOR_COMMAND):
            declared.append(sessions["px4_bridge"].declare_queryable(
                t.key("1"), lambda q, n=t.name: q.reply(q.key_expr, n)))
        time.sleep(2.0)
        for name, s in sessions.items():
            for t in owned:
                s.put(t.key("1"), name)
            for t in (keys.VEHICLE_COMMAND, keys.OPERATOR_COMMAND):
                if any(r.ok is not None for r in s.get(t.key("1"), timeout=1.0)):
                    asked[t.name].add(name)
        time.sleep(0.5)
    finally:
        for s in (*sessions.values(), listener):
            s.close()
    for t in owned:
        assert heard[t.name] == set(security.OWNERS[t.name]), t.name
    for name, askers in security.COMMAND_ASKERS.items():
        # the bridge answers its own queries locally; every other asker is the policy's
        assert asked[name] - {"px4_bridge"} == set(askers), name
