"""The sequencer's reading of PX4's answers (services/controller/vehicle_view.py): a refusal, and an
accepted command the status does not show, each said as a sentence."""

from __future__ import annotations

from schemas.messages import VehicleCommandResult, VehicleStatus
from services.controller.vehicle_view import describe_refusal, describe_unconfirmed


def test_an_accepted_command_the_status_does_not_show_says_what_it_shows_instead():
    hold = VehicleStatus(link_up=True, nav_state=4, nav_state_name="AUTO_LOITER")
    assert describe_unconfirmed("set_mode", hold, 2.5) == ("PX4 accepted OFFBOARD but the status still shows "
                                                           "AUTO_LOITER after 2.5 s")
    assert describe_unconfirmed("land", hold, 2.5) == ("PX4 accepted LAND but the status still shows AUTO_LOITER "
                                                       "after 2.5 s")
    assert describe_unconfirmed("arm", hold, 2.5) == ("PX4 accepted arming but the status still shows disarmed "
                                                      "after 2.5 s")
    assert describe_unconfirmed("disarm", None, 3.0) == ("PX4 accepted disarming but the status still shows armed "
                                                         "after 3 s")
    assert describe_unconfirmed("land", None, 2.5).endswith("still shows UNKNOWN after 2.5 s")


def test_refusal_texts_prefer_the_relevant_line():
    res = VehicleCommandResult(command="arm", ok=False, result=1, result_name="TEMPORARILY_REJECTED",
                               status_texts=["Takeoff detected", "Arming denied: Resolve system health failures first"])
    assert describe_refusal("arm", res, "", []) == \
        "PX4 refused arming: Arming denied: Resolve system health failures first"
    res = VehicleCommandResult(command="arm", ok=False, result=-1, message="no COMMAND_ACK within 3.0 s")
    assert describe_refusal("arm", res, "", []) == "no acknowledgement from PX4 for arming: no COMMAND_ACK within 3.0 s"
