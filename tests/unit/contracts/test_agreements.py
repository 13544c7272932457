"""Numbers two services must agree on, linked here so that a change to one side fails until the
other follows (a comment beside one of them would not)."""

from __future__ import annotations

from services.controller.sequencer_config import SequencerConfig
from services.estimator.models import EkfParams, default_params, vertical_params
from services.px4.clock import REBOOT_JUMP_US
from services.px4_bridge.samples import IMU_GAP_S


def test_the_controller_takes_off_only_after_the_estimator_re_referenced_its_altimeter():
    # after an altimeter reset the estimator re-learns the offset for alt_reset_window_s; a take-off
    # inside that window makes a wrong offset a height error for the whole flight
    window_s = vertical_params(default_params("default")).alt_reset_window_s
    assert SequencerConfig().alt_settle_s > window_s


def test_an_imu_gap_is_the_same_length_at_the_bridge_and_in_the_estimator():
    # the bridge counts an interval above IMU_GAP_S as a gap; the estimator does not propagate a dt
    # above its max_dt_s but flags it as lost samples: one length, so both counters count the same
    assert EkfParams().max_dt_s == IMU_GAP_S


def test_the_estimator_restarts_on_the_clock_of_a_reboot_as_px4s_rule_says():
    assert EkfParams().clock_reset_s * 1e6 == REBOOT_JUMP_US
