"""The mesh's security, without processes: credentials, the access-control policy built from the key
table, a session opened with them, and who may force a disarm in the air."""

from __future__ import annotations

import os
import stat

import pytest
import zenoh

from harness.processes import free_port_base
from schemas import keys
from services.px4 import mavlink as mav
from services.px4_bridge import commands
from services.runtime import ConfigError, build_config, security


def test_credentials_give_each_identity_a_folder_with_the_ca_and_its_own_certificate_and_key(tmp_path):
    from cryptography import x509

    folder = security.create(tmp_path / "c", vehicles=("1", "2"))
    ca = x509.load_pem_x509_certificate((folder / "ca.pem").read_bytes())
    made = security.identities(("1", "2"))
    # each vehicle's services named with the vehicle, the deployment's people and tools once
    assert set(made) == {f"{r}.{v}" for r in security.VEHICLE_ROLES for v in "12"} | {"operator", "observer", "router"}
    assert sorted(p.name for p in folder.iterdir()) == sorted([*made, "ca.pem", "ca.key", "deployment.json"])
    assert security.deployment_vehicles(folder) == ("1", "2") == security.deployment_vehicles(folder / "router")
    for name in made:
        own = folder / name
        # all a host or container of that identity needs, and nothing else (never ca.key); the
        # router's policy names every vehicle, so it has the deployment's list too
        extra = ["deployment.json"] if name == "router" else []
        assert sorted(p.name for p in own.iterdir()) == sorted(["ca.pem", f"{name}.pem", f"{name}.key", *extra])
        assert (own / "ca.pem").read_bytes() == (folder / "ca.pem").read_bytes()
        cert = x509.load_pem_x509_certificate((own / f"{name}.pem").read_bytes())
        assert cert.subject.rfc4514_string() == f"CN={name}"
        assert cert.issuer == ca.subject
        cert.verify_directly_issued_by(ca)  # raises if not signed by the CA
        assert stat.S_IMODE(os.stat(own / f"{name}.key").st_mode) == 0o600
        assert stat.S_IMODE(os.stat(own).st_mode) == 0o700
        # found from the deployment's folder and from the identity's own (a container's mount)
        assert security.identity_files(folder, name) == security.identity_files(own, name)
    assert stat.S_IMODE(os.stat(folder / "ca.key").st_mode) == 0o600
    assert stat.S_IMODE(os.stat(folder).st_mode) == 0o700
    with pytest.raises(security.CredentialsError, match="in use"):
        security.create(folder, vehicles=("2",))


def test_a_vehicle_added_to_a_deployment_is_signed_by_its_ca_and_named_in_its_list(tmp_path):
    from cryptography import x509

    folder = security.create(tmp_path / "c")
    first = (folder / "controller.1" / "controller.1.pem").read_bytes()
    security.create(folder, vehicles=("3",))
    assert security.deployment_vehicles(folder) == ("1", "3") == security.deployment_vehicles(folder / "router")
    assert (folder / "controller.1" / "controller.1.pem").read_bytes() == first  # the others' untouched
    ca = x509.load_pem_x509_certificate((folder / "ca.pem").read_bytes())
    x509.load_pem_x509_certificate((folder / "controller.3" / "controller.3.pem").read_bytes()
                                   ).verify_directly_issued_by(ca)


def test_identities_name_their_vehicle_and_a_bad_vehicle_id_is_refused(tmp_path):
    assert security.identity("controller", "7") == "controller.7"
    assert security.identity("operator", "7") == "operator"  # every vehicle's
    assert (security.role_of("px4_bridge.alpha-2"), security.vehicle_of("px4_bridge.alpha-2")) == ("px4_bridge",
                                                                                                    "alpha-2")
    assert security.vehicle_of("operator") is None
    assert security.identity_for("estimator", "2") == "estimator.2"
    assert security.identity_for("flightstack-cmd", "2") == "operator"
    with pytest.raises(ValueError, match=r"vehicle id 'a\.b'"):
        security.create(tmp_path / "c", vehicles=("a.b",))
    with pytest.raises(security.CredentialsError, match=r"name no vehicles.*--vehicle N --overwrite"):
        security.deployment_vehicles(tmp_path)


@pytest.mark.skipif(os.geteuid() != 0, reason="giving files to another user needs root")
def test_uid_gives_the_containers_folders_to_their_user_and_keeps_the_people_s(tmp_path):
    folder = security.create(tmp_path / "c", owner=(10001, 10002))
    for name in security.identities(roles=security.CONTAINER_ROLES):
        for path in (folder / name, *(folder / name).iterdir()):
            assert (path.stat().st_uid, path.stat().st_gid) == (10001, 10002), path
    for name in ("operator", "observer"):  # a person's and a tool's keys stay the creator's
        assert (folder / name / f"{name}.key").stat().st_uid == os.geteuid()
    assert (folder / "ca.key").stat().st_uid == os.geteuid()


def test_uid_of_someone_else_without_root_is_refused_with_the_ways_out(tmp_path, monkeypatch):
    monkeypatch.setattr(os, "geteuid", lambda: 1000)
    with pytest.raises(security.CredentialsError,
                       match=r"cannot give the keys to uid 10001: only root.*FLIGHTSTACK_UID=1000"):
        security.create(tmp_path / "c", owner=(10001, 10001))
    assert not (tmp_path / "c").exists()  # nothing half made


def test_unreadable_or_broken_credentials_name_the_file(tmp_path):
    folder = security.create(tmp_path / "c", roles=("estimator",))
    own = folder / "estimator.1"
    (own / "estimator.1.key").write_text("not a key")
    with pytest.raises(security.CredentialsError,
                       match=r"estimator\.1\.key is not a PEM file \(estimator\.1's private key\)"):
        security.identity_files(folder, "estimator.1")
    (own / "estimator.1.key").unlink()
    (own / "estimator.1.key").mkdir()  # what a bind mount of a missing file leaves
    with pytest.raises(security.CredentialsError,
                       match=r"estimator\.1\.key is a folder, not estimator\.1's private key"):
        security.identity_files(own, "estimator.1")
    with pytest.raises(security.CredentialsError, match=r"credentials folder .*nothing does not exist: make them"):
        security.identity_files(tmp_path / "nothing", "estimator.1")


def test_a_router_of_another_deployment_is_told_apart_from_one_not_up_yet(tmp_path):
    """Zenoh says "unable to connect" for both; the handshake with our CA tells them apart."""
    import socket
    import ssl
    import threading

    ours = security.create(tmp_path / "ours", roles=("estimator", "router"))
    theirs = security.create(tmp_path / "theirs", roles=("estimator", "router"))
    tls = security.zenoh_tls(ours, "estimator.1")
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    port = listener.getsockname()[1]
    endpoint = f"tls/127.0.0.1:{port}"
    listener.close()
    assert security.tls_refusal(endpoint, tls) == ""  # nothing listens: not up yet, keep waiting

    def serve(folder, accepted: list) -> socket.socket:
        ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
        ca, cert, key = security.identity_files(folder, "router")
        ctx.load_cert_chain(cert, key)
        ctx.load_verify_locations(ca)
        ctx.verify_mode = ssl.CERT_REQUIRED
        srv = socket.create_server(("127.0.0.1", 0))

        def loop():
            while True:
                try:
                    conn, _ = srv.accept()
                except OSError:
                    return
                try:
                    with ctx.wrap_socket(conn, server_side=True) as link:
                        accepted.append(link.getpeercert()["subject"])
                        link.recv(1)
                except (OSError, ssl.SSLError):
                    pass

        threading.Thread(target=loop, daemon=True).start()
        return srv

    for folder, verdict in ((ours, ""), (theirs, "another deployment")):
        accepted: list = []
        srv = serve(folder, accepted)
        try:
            why = security.tls_refusal(f"tls/127.0.0.1:{srv.getsockname()[1]}", tls, timeout_s=2.0)
        finally:
            srv.close()
        assert (verdict in why) if verdict else why == "", why
    # a plain tcp/ endpoint is not ours to judge
    assert security.tls_refusal("tcp/127.0.0.1:1", tls) == ""


def test_every_key_of_the_table_has_an_owner_in_the_policy():
    # a new key cannot join the table without saying who may publish it
    owned = set(security.OWNERS) | {keys.SERVICE_STATUS.name}
    assert owned == {t.name for t in keys.TOPICS}
    for name, owners in security.OWNERS.items():
        assert owners and set(owners) <= set(security.ROLES), name
    assert security.OWNERS[keys.ATTITUDE_SETPOINT.name] == ("controller",)
    assert security.OWNERS[keys.IMU.name] == ("px4_bridge",)
    assert security.OWNERS[keys.ESTIMATOR_STATE.name] == ("estimator",)
    assert security.COMMAND_ASKERS[keys.OPERATOR_COMMAND.name] == ("operator",)


def test_a_session_opens_with_the_policy_and_the_certificates(tmp_path):
    folder = security.create(tmp_path / "c")
    conf = build_config("controller", env={"FLIGHTSTACK_CREDENTIALS": str(folder),
                                           "FLIGHTSTACK_ZENOH_PORT_BASE": str(free_port_base())})
    assert conf.identity == "controller.1"
    assert all(e.startswith("tls/") for e in conf.zenoh["listen"]["endpoints"] + conf.zenoh["connect"]["endpoints"])
    assert conf.zenoh["access_control"]["enabled"]
    zenoh.open(zenoh.Config.from_json5(conf.zenoh_json())).close()  # zenoh accepts all of it


def test_credentials_errors_name_what_is_missing(tmp_path):
    folder = security.create(tmp_path / "c", roles=("controller", "operator"))
    with pytest.raises(ConfigError,
                       match=r"no certificate for identity 'estimator\.1' in .* \(it has: controller\.1, operator\)"):
        build_config("estimator", env={"FLIGHTSTACK_CREDENTIALS": str(folder)})
    # vehicle 2's controller has no certificate in a deployment of vehicle 1
    with pytest.raises(ConfigError, match=r"no certificate for identity 'controller\.2'"):
        build_config("controller", env={"FLIGHTSTACK_CREDENTIALS": str(folder), "FLIGHTSTACK_VEHICLE": "2"})
    with pytest.raises(ConfigError, match=r"holds no ca\.pem"):
        build_config("controller", env={"FLIGHTSTACK_CREDENTIALS": str(tmp_path)})
    # tools run as the operator unless told otherwise
    assert build_config("flightstack-cmd", env={"FLIGHTSTACK_CREDENTIALS": str(folder)}).identity == "operator"
    # a client hears everything through its router: the router enforces, the client cannot
    client = build_config("controller", env={"FLIGHTSTACK_CREDENTIALS": str(folder),
                                             "FLIGHTSTACK_ZENOH_MODE": "client"})
    assert "access_control" not in client.zenoh


@pytest.mark.parametrize(("command", "force", "param", "key", "refused"), [
    ("arm", True, None, commands.CONTROLLER_KEY, "only an operator"),  # PX4's pre-flight checks skipped
    ("arm", True, None, commands.OPERATOR_KEY, ""),
    ("arm", False, None, commands.CONTROLLER_KEY, ""),
    ("set_param", False, "COM_OF_LOSS_T", commands.CONTROLLER_KEY, "COM_OF_LOSS_T is a safety parameter"),
    ("set_param", False, "nav_dll_act", commands.CONTROLLER_KEY, "NAV_DLL_ACT is a safety parameter"),
    ("set_param", False, "CBRK_SUPPLY_CHK", commands.CONTROLLER_KEY, "safety parameter"),
    ("set_param", False, "COM_OF_LOSS_T", commands.OPERATOR_KEY, ""),
    ("set_param", False, "MPC_XY_VEL_MAX", commands.CONTROLLER_KEY, ""),
    ("get_param", False, "COM_OF_LOSS_T", commands.CONTROLLER_KEY, ""),  # reading is no danger
])
def test_what_weakens_a_safety_check_needs_the_operator_key(command, force, param, key, refused):
    why = commands.authorise(command, force=force, in_air=False, asked_on=key, armed=False,
                             landed_state=mav.MAV_LANDED_STATE_ON_GROUND, param_name=param)
    assert (refused in why) if refused else why == "", why


def test_each_command_key_has_one_asker_who_is_the_identity_logged():
    assert commands.ASKER == {commands.CONTROLLER_KEY: "controller", commands.OPERATOR_KEY: "operator"}
    askers = security.COMMAND_ASKERS
    assert askers == {keys.VEHICLE_COMMAND.name: ("controller",), keys.OPERATOR_COMMAND.name: ("operator",)}


@pytest.mark.parametrize(("command", "force", "in_air", "key", "landed", "refused"), [
    ("disarm", True, False, commands.CONTROLLER_KEY, mav.MAV_LANDED_STATE_IN_AIR, "only an operator"),
    ("disarm", True, True, commands.CONTROLLER_KEY, mav.MAV_LANDED_STATE_IN_AIR, "operator's flag"),
    ("disarm", True, False, commands.OPERATOR_KEY, mav.MAV_LANDED_STATE_IN_AIR, "--in-air"),
    ("disarm", True, False, commands.OPERATOR_KEY, mav.MAV_LANDED_STATE_UNDEFINED, "--in-air"),
    ("disarm", True, True, commands.OPERATOR_KEY, mav.MAV_LANDED_STATE_IN_AIR, ""),
    ("disarm", True, False, commands.CONTROLLER_KEY, mav.MAV_LANDED_STATE_ON_GROUND, ""),
    ("disarm", False, False, commands.CONTROLLER_KEY, mav.MAV_LANDED_STATE_IN_AIR, ""),  # PX4 judges it
    ("set_mode", False, False, commands.CONTROLLER_KEY, mav.MAV_LANDED_STATE_IN_AIR, ""),
])
def test_a_forced_disarm_in_the_air_needs_an_operator_and_the_explicit_flag(command, force, in_air, key, landed,
                                                                             refused):
    why = commands.authorise(command, force=force, in_air=in_air, asked_on=key, armed=True, landed_state=landed)
    assert (refused in why) if refused else why == "", why
