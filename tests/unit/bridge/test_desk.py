"""The command desk (desk.py): who may ask what, expiry, a link that is down, on its ports."""

from __future__ import annotations

import logging

from schemas.messages import VehicleCommandRequest
from services.px4_bridge import commands
from services.px4_bridge.desk import CommandDesk
from tests.support.builders import NOW_US
from tests.support.builders import command_outcome as _outcome


class _Vehicle:
    armed, landed_state = True, 2  # in the air


def _desk(link_down="", ran=None, mesh_authenticated=True):
    stats = {k: 0 for k in ("commands", "commands_ok", "commands_busy", "commands_expired", "commands_unauthorised")}

    def run(spec, t0):
        ran.append(spec.what)
        return _outcome()

    return CommandDesk(run, lambda: link_down, _Vehicle(), {}, stats, logging.getLogger("t"), attempts=1,
                       confirm=False, mesh_authenticated=mesh_authenticated, mono_s=lambda: 100.0,
                       wall_us=lambda: NOW_US), stats


def test_the_desk_refuses_a_forced_disarm_in_the_air_from_the_controller_and_runs_a_land():
    ran: list = []
    desk, stats = _desk(ran=ran)
    res = desk.answer(VehicleCommandRequest(command="disarm", force=True, pub_us=NOW_US))
    assert not res.ok and res.result_name == "UNAUTHORISED" and ran == []
    assert desk.answer(VehicleCommandRequest(command="land", pub_us=NOW_US)).ok and len(ran) == 1
    assert stats["commands"] == 2 and stats["commands_unauthorised"] == 1 and stats["commands_ok"] == 1


def test_the_desk_sends_nothing_when_expired_or_linkless():
    ran: list = []
    desk, stats = _desk(ran=ran)
    res = desk.answer(VehicleCommandRequest(command="land", timeout_s=1.0, pub_us=NOW_US - 60_000_000))
    assert res.result_name == "EXPIRED" and stats["commands_expired"] == 1
    desk, _ = _desk(link_down="no PX4 heartbeat for 4.0 s", ran=ran)
    res = desk.answer(VehicleCommandRequest(command="land", pub_us=NOW_US))
    assert not res.ok and "link to PX4 is down (no PX4 heartbeat for 4.0 s)" in res.message
    assert ran == []


def test_every_command_is_logged_and_counted_with_the_identity_of_its_key(caplog):
    ran: list = []
    desk, stats = _desk(ran=ran)
    with caplog.at_level(logging.INFO, logger="t"):
        desk.answer(VehicleCommandRequest(command="land", pub_us=NOW_US, requester="I am the operator"))
        desk.answer(VehicleCommandRequest(command="arm", force=True, pub_us=NOW_US))
        desk.answer(VehicleCommandRequest(command="set_param", param_name="COM_OF_LOSS_T", param_value=0.0,
                                          pub_us=NOW_US), commands.OPERATOR_KEY)
    fields = [r.fields for r in caplog.records]
    # the key's identity, never the request's own claim (kept beside it as "declared")
    assert [f["requester"] for f in fields] == ["controller.1", "controller.1", "operator"]
    assert fields[0]["declared"] == "I am the operator"
    assert "forced arm skips PX4's pre-flight checks" in caplog.records[1].getMessage()
    assert ran == ["land", "set_param COM_OF_LOSS_T = 0"]
    assert stats["commands_from_controller"] == 2 and stats["commands_refused_controller"] == 1
    assert stats["commands_from_operator"] == 1 and "commands_refused_operator" not in stats


def test_on_an_open_mesh_the_identity_is_said_to_be_unauthenticated(caplog):
    desk, _ = _desk(ran=[], mesh_authenticated=False)
    with caplog.at_level(logging.INFO, logger="t"):
        desk.answer(VehicleCommandRequest(command="land", pub_us=NOW_US))
    assert caplog.records[-1].fields["requester"] == "controller.1 (unauthenticated)"
