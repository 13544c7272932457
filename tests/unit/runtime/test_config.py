"""Layered config: default, then json5 file, then environment, then CLI flags."""

from __future__ import annotations

import argparse

import pytest

from services.runtime import ConfigError, add_runtime_args, build_config


def _args(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_runtime_args(p)
    return p.parse_args(list(argv))


def test_default_is_a_loopback_peer_mesh_without_multicast():
    c = build_config("estimator", env={})
    z = c.zenoh
    assert z["mode"] == "peer"
    assert z["scouting"]["multicast"]["enabled"] is False
    assert z["listen"]["endpoints"] == ["tcp/127.0.0.1:7453"]
    assert "tcp/127.0.0.1:7452" in z["connect"]["endpoints"]
    assert "tcp/127.0.0.1:7453" not in z["connect"]["endpoints"]
    assert c.vehicle == "1"


def test_port_base_moves_the_whole_mesh():
    c = build_config("sim", env={"FLIGHTSTACK_ZENOH_PORT_BASE": "30000"})
    assert c.zenoh["listen"]["endpoints"] == ["tcp/127.0.0.1:30001"]
    assert all(e.startswith("tcp/127.0.0.1:300") for e in c.zenoh["connect"]["endpoints"])


def test_mesh_spans_hosts_by_host_and_peers():
    env = {"FLIGHTSTACK_ZENOH_MESH_HOST": "10.0.0.2", "FLIGHTSTACK_ZENOH_MESH_PEERS": "10.0.0.1, 10.0.0.3"}
    z = build_config("controller", env=env).zenoh
    assert z["listen"]["endpoints"] == ["tcp/10.0.0.2:7454"]
    connect = z["connect"]["endpoints"]
    assert "tcp/10.0.0.2:7453" in connect and "tcp/10.0.0.2:7454" not in connect
    assert "tcp/10.0.0.1:7452" in connect and "tcp/10.0.0.3:7455" in connect
    assert "tcp/10.0.0.1:7454" in connect  # a controller elsewhere is another peer
    with pytest.raises(ConfigError, match="mesh host"):
        build_config("controller", env={"FLIGHTSTACK_ZENOH_MESH_PEERS": "10.0.0.1:7447"})


def test_unknown_tool_connects_but_does_not_listen():
    c = build_config("flightstack-status", env={})
    assert c.zenoh["listen"]["endpoints"] == []
    assert len(c.zenoh["connect"]["endpoints"]) == 6


def test_file_then_env_then_cli(tmp_path):
    f = tmp_path / "z.json5"
    f.write_text("{ mode: 'client', connect: { endpoints: ['tcp/10.0.0.1:7447'] }, // comment\n"
                 " transport: { shared_memory: { enabled: false } } }")
    env = {"FLIGHTSTACK_ZENOH_CONFIG": str(f)}
    c = build_config("controller", env=env)
    assert c.zenoh["mode"] == "client"
    assert c.zenoh["connect"]["endpoints"] == ["tcp/10.0.0.1:7447"]
    assert c.zenoh["transport"]["shared_memory"]["enabled"] is False
    assert c.zenoh["scouting"]["multicast"]["enabled"] is False  # default kept under the file

    env["FLIGHTSTACK_ZENOH_CONNECT"] = "tcp/10.0.0.2:7447, tcp/10.0.0.3:7447"
    env["FLIGHTSTACK_VEHICLE"] = "uav2"
    c = build_config("controller", env=env)
    assert c.zenoh["connect"]["endpoints"] == ["tcp/10.0.0.2:7447", "tcp/10.0.0.3:7447"]
    assert c.vehicle == "uav2"

    c = build_config("controller", _args("--connect", "tcp/10.0.0.9:7447", "--zenoh-mode", "router",
                                         "--listen", "tcp/0.0.0.0:7447", "--vehicle", "3"), env=env)
    assert c.zenoh["connect"]["endpoints"] == ["tcp/10.0.0.9:7447"]
    assert c.zenoh["mode"] == "router"
    assert c.zenoh["listen"]["endpoints"] == ["tcp/0.0.0.0:7447"]
    assert c.vehicle == "3"


def test_listen_none_means_no_listener():
    c = build_config("sim", env={"FLIGHTSTACK_ZENOH_LISTEN": "none"})
    assert c.zenoh["listen"]["endpoints"] == []


@pytest.mark.parametrize(
    ("env", "match"),
    [
        ({"FLIGHTSTACK_ZENOH_MODE": "mesh"}, "zenoh mode"),
        ({"FLIGHTSTACK_ZENOH_CONNECT": "127.0.0.1:7447"}, "needs a protocol"),
        ({"FLIGHTSTACK_ZENOH_PORT_BASE": "seven"}, "not an integer"),
        ({"FLIGHTSTACK_ZENOH_PORT_BASE": "80"}, "within"),
        ({"FLIGHTSTACK_ZENOH_CONFIG": "/nonexistent/z.json5"}, "does not exist"),
        ({"FLIGHTSTACK_VEHICLE": "a/b"}, "vehicle id"),
        ({"FLIGHTSTACK_LOG_LEVEL": "LOUD"}, "log level"),
    ],
)
def test_bad_settings_name_themselves(env, match):
    with pytest.raises(ConfigError, match=match):
        build_config("sim", env=env)


def test_bad_json5_file_is_a_clear_error(tmp_path):
    f = tmp_path / "bad.json5"
    f.write_text("{ mode: ")
    with pytest.raises(ConfigError, match="not valid json5"):
        build_config("sim", env={"FLIGHTSTACK_ZENOH_CONFIG": str(f)})


def test_zenoh_cfg_sets_one_key_over_everything_else():
    p = argparse.ArgumentParser()
    add_runtime_args(p)
    args = p.parse_args(["--zenoh-cfg", "transport/link/tx/lease:3000", "--zenoh-cfg", 'mode:"client"',
                         "--zenoh-cfg", "scouting/gossip/enabled:false"])
    conf = build_config("controller", args, env={})
    assert conf.zenoh["transport"]["link"]["tx"]["lease"] == 3000
    assert conf.zenoh["mode"] == "client" and conf.zenoh["scouting"]["gossip"]["enabled"] is False
    assert conf.zenoh["scouting"]["multicast"]["enabled"] is False  # the rest of the default stays
    for bad, message in (("lease3000", "expected KEY:VALUE"), ("a/b:{", "not json5"),
                         ("mode/x:1", "'mode' is not an object")):
        with pytest.raises(ConfigError, match=message):
            build_config("controller", p.parse_args(["--zenoh-cfg", bad]), env={})


def test_the_mesh_over_quic_keeps_its_ports_takes_both_reliabilities_and_needs_credentials(tmp_path):
    from services.runtime import security

    with pytest.raises(ConfigError, match="mesh link quic needs credentials"):
        build_config("estimator", env={"FLIGHTSTACK_ZENOH_MESH_LINK": "quic"})
    with pytest.raises(ConfigError, match="mesh link 'udp' is not one of tcp, quic"):
        build_config("estimator", env={"FLIGHTSTACK_ZENOH_MESH_LINK": "udp"})
    folder = security.create(tmp_path / "c", roles=("estimator",))
    conf = build_config("estimator", env={"FLIGHTSTACK_ZENOH_MESH_LINK": "quic", "FLIGHTSTACK_CREDENTIALS": str(folder),
                                          "FLIGHTSTACK_ZENOH_PORT_BASE": "7450"})
    assert conf.zenoh["listen"]["endpoints"] == ["quic/127.0.0.1:7453?mixed_rel=1"]
    assert "quic/127.0.0.1:7452?mixed_rel=1" in conf.zenoh["connect"]["endpoints"]
    assert conf.zenoh["transport"]["unicast"]["compression"] == {"enabled": True}
    assert "tls" in conf.zenoh["transport"]["link"]  # QUIC's TLS is the deployment's mutual TLS


def test_the_loop_s_streams_are_best_effort_and_events_reliable():
    from schemas import keys

    assert {keys.IMU.name, keys.ATTITUDE_SETPOINT.name, keys.ESTIMATOR_STATE.name} <= keys.BEST_EFFORT
    for t in (keys.VEHICLE_STATUS, keys.STATUSTEXT, keys.COMMAND_ACK, keys.CONTROLLER_STATUS, keys.SERVICE_STATUS,
              keys.VEHICLE_COMMAND, keys.OPERATOR_COMMAND, keys.LOOP_LATENCY):
        assert t.name not in keys.BEST_EFFORT, t.name  # a change of state is never lost on a lossy link
