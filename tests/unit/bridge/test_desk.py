"""The command desk (desk.py): who may ask what, expiry, a link that is down, on its ports."""

from __future__ import annotations

import logging

from schemas.messages import VehicleCommandRequest
from services.px4_bridge.desk import CommandDesk
from tests.support.builders import NOW_US
from tests.support.builders import command_outcome as _outcome


class _Vehicle:
    armed, landed_state = True, 2  # in the air


def _desk(link_down="", ran=None):
    stats = {k: 0 for k in ("commands", "commands_ok", "commands_busy", "commands_expired", "commands_unauthorised")}

    def run(spec, t0):
        ran.append(spec.what)
        return _outcome()

    return CommandDesk(run, lambda: link_down, _Vehicle(), {}, stats, logging.getLogger("t"), attempts=1,
                       confirm=False, mesh_authenticated=True, mono_s=lambda: 100.0,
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
