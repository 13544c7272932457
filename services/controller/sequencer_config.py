"""The sequencer's settings: every timing and limit of the offboard sequence, with its unit in the
name and why it has its value, and the checks that refuse a bad one (ValueError naming it)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from services.controller.actions import SETPOINT_KINDS


@dataclass
class SequencerConfig:
    """Timing and limits of the sequence (units in the names)."""

    # "attitude": our cascade flies (SET_ATTITUDE_TARGET); "position": PX4's own position
    # controller flies the same mission from SET_POSITION_TARGET_LOCAL_NED on PX4's local position
    # (its EKF2), and PX4's LAND mode lands it: the baseline our controller is measured against
    setpoint_kind: str = "attitude"
    # An estimate hole in flight (estimator stalled, IMU stream interrupted): from
    # ride_through_after_s on, level attitude at the learnt hover thrust on fresh setpoints, the
    # mission resuming when estimates return; older than estimate_timeout_s (local receive time)
    # the estimate is stale: FAILSAFE (PX4 lands). Holes up to 0.5 s are ridden through (the 0.1 s
    # over it absorb the scheduler's jitter: a 0.5 s SIGSTOP of the estimator measured 512 ms); a
    # vehicle without estimates holds level that long within 2 cm (measured), not for long: PX4's
    # own offboard-loss failsafe is at COM_OF_LOSS_T (1 s)
    estimate_timeout_s: float = 0.6
    ride_through_after_s: float = 0.06
    # our setpoints as the bridge's gate saw them (VehicleStatus.setpoint_sources), judged over
    # this window: most of them refused, or most of them never heard, while armed: FAILSAFE
    setpoint_watch_s: float = 1.0
    status_timeout_s: float = 3.0  # VehicleStatus older than this: link to the bridge lost
    start_timeout_s: float = 60.0  # WAIT_LINK + WAIT_ESTIMATE longer than this: abort (0 = wait forever)
    # idle setpoints before asking for OFFBOARD. PX4 accepts OFFBOARD while disarmed whatever the
    # stream (UserModeIntention.cpp) and arms in OFFBOARD once a setpoint has refreshed its offboard
    # signal (offboardCheck.cpp): measured on PX4 SITL, arming succeeds with no lead at all, so a
    # tenth of a second is margin, not need
    stream_s: float = 0.1
    # The stream starts once PX4's pre-arm checks pass (SYS_STATUS PREARM_CHECK, VehicleStatus.
    # prearm_ok). An autopilot that does not report them: once its uptime (the estimate's t_us is
    # PX4's boot clock) reaches this, as PX4 refuses arming its first ~5 s (0: no wait)
    min_px4_uptime_s: float = 5.5
    # PX4 still reporting failed pre-arm checks after this long: try anyway, so that PX4's
    # refusal says why (its reason text) instead of the controller waiting silently
    prearm_wait_max_s: float = 10.0
    # take off only this long after the estimator's last altimeter reset (PX4 recalibrating its
    # barometer, e.g. SENS_BAR_AUTOCAL against GNSS a few seconds after boot): after a reset the
    # estimate's height settles onto the altimeter again, exactly while the vehicle stands still
    # but not in a climb, where an offset not yet settled becomes a height error for the whole
    # flight. Waiting on the ground costs only idle time, armed (the check below keeps it well
    # inside PX4's COM_DISARM_PRFLT), so the wait is generous: it must outlast whatever the
    # estimator takes to settle, which the controller does not see (it sees only the reset count)
    alt_settle_s: float = 1.0
    # start the stream so that OFFBOARD is requested this long before PX4's next heartbeat (for a
    # bridge that confirms modes on PX4's 1 Hz heartbeats only; ours asks PX4 for a heartbeat
    # right after the command, so this is off by default)
    heartbeat_lead_s: float = 0.0
    heartbeat_period_s: float = 1.0
    min_stream_setpoints: int = 5
    # thrust while streaming on the ground before arming: at most 0.09, so that PX4's land detector
    # keeps the armed vehicle landed (and a disarm is accepted) until the take-off
    idle_thrust: float = 0.05
    idle_period_s: float = 0.02  # idle setpoints on a fixed grid of this period (50 Hz)
    # the flight's setpoints at most this often (by the IMU time of the estimates they answer): the
    # control law runs on every estimate, but PX4's attitude controller runs at its IMU integration
    # rate (IMU_INTEG_RATE, 200 Hz by default: src/modules/sensors/vehicle_imu/imu_parameters.c), so
    # a faster stream is not flown; at a 1 kHz IMU it would cost the bridge, the estimator and the
    # recorder 4x the messages
    max_setpoint_hz: float = 250.0
    confirm_timeout_s: float = 2.5  # an accepted command must show in the status by then
    command_timeout_s: float = 3.0  # the bridge's own timeout for one command (request.timeout_s)
    answer_grace_s: float = 4.0  # no result at all this long after command_timeout_s: failed
    # stopping or aborting while an arm command is in flight: wait this long for its answer (if PX4
    # accepted it, the vehicle is disarmed again)
    arm_answer_wait_s: float = 4.0
    max_retries: int = 8
    backoff_s: float = 0.5  # first retry delay; doubles each retry ...
    backoff_max_s: float = 2.0  # ... up to this
    yaw_rad: float | None = None  # heading to hold; None: PX4's heading when streaming starts (else 0)
    settle_s: float = 0.5  # takeoff / altitude step settled for this long before the next step
    land_speed_m_s: float = 0.7  # descent speed above slow_height_m
    touchdown_speed_m_s: float = 0.3  # descent speed below it
    slow_height_m: float = 1.5
    touchdown_vz_m_s: float = 0.5  # PX4 says landed and |vz| below this: touchdown
    # Ground contact, from what the vehicle does: below slow_height_m, descending commanded, no
    # vertical motion (|vz| below still_vz_m_s) although the cascade has taken the thrust at least
    # contact_thrust_margin below the hover thrust, for still_s. In free air that thrust would
    # accelerate the vehicle down at ~2 m/s^2; on the ground it does nothing.
    still_vz_m_s: float = 0.12
    still_s: float = 0.3
    contact_thrust_margin: float = 0.05
    # then the thrust goes down to landed_thrust within thrust_cut_s: PX4's land detector
    # (MulticopterLandDetector.cpp) needs thrust <= MPC_MANTHR_MIN + 0.01 (0.09) for "maybe landed"
    # and refuses to disarm before it concludes. Should the vehicle fall (descending faster than
    # fall_vz_m_s) the contact was false: the descent resumes under control
    landed_thrust: float = 0.0
    thrust_cut_s: float = 0.3
    fall_vz_m_s: float = 0.5
    land_timeout_s: float = 120.0  # LAND longer than this: failsafe (PX4 lands)
    # FAILSAFE, PX4 landing by itself: keep watching (commanding nothing) until it disarms, at most
    # this long, so that the outcome (landed and disarmed, or not) is known (0: stop at once)
    failsafe_watch_s: float = 60.0
    # after touchdown, wait this long for PX4 to say landed before disarming (at once when it does):
    # PX4's land detector needs ~1 s of low thrust and no motion by its own EKF2 estimate, which on
    # PX4 SIH wanders (measured: "Landing detected" 3.8-4.2 s after the thrust cut in 2 flights)
    land_detect_wait_s: float = 6.0
    position_timeout_s: float = 0.5  # local position older than this: no horizontal hold
    # a vehicle outside the envelope (closing.EnvelopeWatch): FAILSAFE (PX4 lands) when the
    # identified thrust-to-weight ratio is below envelope_min_thrust_to_weight, or the collective
    # stays at its maximum for envelope_saturation_s while climbing or holding. The envelope's
    # weakest vehicle (thrust-to-weight 1.4, hovering at 0.71 of an 0.8 maximum) climbs saturated
    # for at most ~2 s at the start of a 3 m step (batch sim, bench/report_identification.py)
    envelope_min_thrust_to_weight: float = 1.2
    envelope_saturation_s: float = 5.0
    # our estimate's roll or pitch this far from PX4's own for this long, while we fly on ours:
    # FAILSAFE (estimate_watch.AttitudeCrossCheck; EKF2 on SIH errs by 1-3 deg, 8 in 5 m/s wind)
    attitude_disagree_deg: float = 15.0
    attitude_disagree_s: float = 0.5
    # PX4 flies its own attitude estimate to our setpoint: EKF2's roll/pitch error (PX4's attitude
    # minus ours at the same instant, low-passed over this, at most this many degrees) is added to
    # the held setpoint so PX4 flies the tilt we meant (estimate_watch.Px4TiltOffset; 0: off)
    px4_tilt_offset_tau_s: float = 0.5
    px4_tilt_offset_max_deg: float = 3.0
    status_period_s: float = 0.1  # status published this often (and on change)

    def validate(self) -> None:
        pos = ("estimate_timeout_s", "ride_through_after_s", "setpoint_watch_s", "status_timeout_s", "stream_s",
               "idle_period_s", "confirm_timeout_s",
               "command_timeout_s", "answer_grace_s", "backoff_s", "backoff_max_s", "land_speed_m_s",
               "touchdown_speed_m_s", "slow_height_m", "touchdown_vz_m_s", "still_vz_m_s", "still_s",
               "land_timeout_s", "land_detect_wait_s", "position_timeout_s", "status_period_s",
               "arm_answer_wait_s", "thrust_cut_s", "fall_vz_m_s", "max_setpoint_hz", "envelope_saturation_s",
               "attitude_disagree_deg", "attitude_disagree_s", "px4_tilt_offset_tau_s")
        for name in pos:
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"sequencer {name} must be > 0, got {v!r}")
        if not (isinstance(self.alt_settle_s, int | float) and 0.0 <= self.alt_settle_s <= 5.0):
            # armed and idle on the ground meanwhile: well inside PX4's COM_DISARM_PRFLT (10 s)
            raise ValueError(f"sequencer alt_settle_s must be within [0, 5] s, got {self.alt_settle_s!r}")
        for name in ("min_px4_uptime_s", "heartbeat_lead_s", "failsafe_watch_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0 <= v <= 600):
                raise ValueError(f"sequencer {name} must be within [0, 600], got {v!r}")
        if not (math.isfinite(self.heartbeat_period_s) and 0.1 <= self.heartbeat_period_s <= 10):
            raise ValueError(f"sequencer heartbeat_period_s must be within [0.1, 10], got {self.heartbeat_period_s!r}")
        if not (math.isfinite(self.start_timeout_s) and self.start_timeout_s >= 0):
            raise ValueError(f"sequencer start_timeout_s must be >= 0, got {self.start_timeout_s!r}")
        if self.setpoint_kind not in SETPOINT_KINDS:
            raise ValueError(f"setpoint_kind {self.setpoint_kind!r} is not one of {', '.join(SETPOINT_KINDS)}")
        if not 0.0 <= self.idle_thrust <= 0.3:
            raise ValueError(f"idle_thrust {self.idle_thrust} must be within [0, 0.3] (it must not lift off)")
        if not 0.0 <= self.landed_thrust <= 0.09:
            raise ValueError(f"landed_thrust {self.landed_thrust} must be within [0, 0.09] (PX4's land detector "
                             "needs thrust <= MPC_MANTHR_MIN + 0.01)")
        if not (math.isfinite(self.px4_tilt_offset_max_deg) and 0.0 <= self.px4_tilt_offset_max_deg <= 10.0):
            raise ValueError(f"px4_tilt_offset_max_deg must be within [0, 10], got {self.px4_tilt_offset_max_deg!r}")
        if not (math.isfinite(self.envelope_min_thrust_to_weight) and 0.0 <= self.envelope_min_thrust_to_weight <= 3.0):
            raise ValueError(f"envelope_min_thrust_to_weight must be within [0, 3], got "
                             f"{self.envelope_min_thrust_to_weight!r}")
        if not (math.isfinite(self.contact_thrust_margin) and 0.0 <= self.contact_thrust_margin <= 0.3):
            raise ValueError(f"contact_thrust_margin must be within [0, 0.3], got {self.contact_thrust_margin!r}")
        if self.max_retries < 0 or self.min_stream_setpoints < 1:
            raise ValueError("max_retries must be >= 0 and min_stream_setpoints >= 1")
        if self.yaw_rad is not None and not math.isfinite(self.yaw_rad):
            raise ValueError(f"yaw_rad must be finite, got {self.yaw_rad!r}")
        if self.ride_through_after_s >= self.estimate_timeout_s:
            raise ValueError(f"ride_through_after_s {self.ride_through_after_s} must be below estimate_timeout_s "
                             f"{self.estimate_timeout_s}")
