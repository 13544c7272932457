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


def test_credentials_give_each_identity_its_own_certificate_and_private_key(tmp_path):
    from cryptography import x509

    folder = security.create(tmp_path / "c")
    ca = x509.load_pem_x509_certificate((folder / "ca.pem").read_bytes())
    for name in security.IDENTITIES:
        cert = x509.load_pem_x509_certificate((folder / f"{name}.pem").read_bytes())
        assert cert.subject.rfc4514_string() == f"CN={name}"
        assert cert.issuer == ca.subject
        cert.verify_directly_issued_by(ca)  # raises if not signed by the CA
        assert stat.S_IMODE(os.stat(folder / f"{name}.key").st_mode) == 0o600
    assert stat.S_IMODE(os.stat(folder / "ca.key").st_mode) == 0o600
    with pytest.raises(security.CredentialsError, match="in use"):
        security.create(folder)


def test_every_key_of_the_table_has_an_owner_in_the_policy():
    # a new key cannot join the table without saying who may publish it
    owned = set(security.OWNERS) | {keys.SERVICE_STATUS.name}
    assert owned == {t.name for t in keys.TOPICS}
    for name, owners in security.OWNERS.items():
        assert owners and set(owners) <= set(security.IDENTITIES), name
    assert security.OWNERS[keys.ATTITUDE_SETPOINT.name] == ("controller",)
    assert security.OWNERS[keys.IMU.name] == ("px4_bridge",)
    assert security.OWNERS[keys.ESTIMATOR_STATE.name] == ("estimator",)
    assert security.COMMAND_ASKERS[keys.OPERATOR_COMMAND.name] == ("operator",)


def test_a_session_opens_with_the_policy_and_the_certificates(tmp_path):
    folder = security.create(tmp_path / "c")
    conf = build_config("controller", env={"FLIGHTSTACK_CREDENTIALS": str(folder),
                                           "FLIGHTSTACK_ZENOH_PORT_BASE": str(free_port_base())})
    assert conf.identity == "controller"
    assert all(e.startswith("tls/") for e in conf.zenoh["listen"]["endpoints"] + conf.zenoh["connect"]["endpoints"])
    assert conf.zenoh["access_control"]["enabled"]
    zenoh.open(zenoh.Config.from_json5(conf.zenoh_json())).close()  # zenoh accepts all of it


def test_credentials_errors_name_what_is_missing(tmp_path):
    folder = security.create(tmp_path / "c", identities=("controller", "operator"))
    with pytest.raises(ConfigError, match="no certificate for identity 'estimator'"):
        build_config("estimator", env={"FLIGHTSTACK_CREDENTIALS": str(folder)})
    with pytest.raises(ConfigError, match=r"holds no ca\.pem"):
        build_config("controller", env={"FLIGHTSTACK_CREDENTIALS": str(tmp_path)})
    # tools run as the operator unless told otherwise
    assert build_config("flightstack-cmd", env={"FLIGHTSTACK_CREDENTIALS": str(folder)}).identity == "operator"
    # a client hears everything through its router: the router enforces, the client cannot
    client = build_config("controller", env={"FLIGHTSTACK_CREDENTIALS": str(folder),
                                             "FLIGHTSTACK_ZENOH_MODE": "client"})
    assert "access_control" not in client.zenoh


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
