"""Every message that crosses a process boundary.

Conventions (the contract; change it only with a SCHEMA_VERSION bump):

- Frames are in the names: ``_ned`` is the local North-East-Down frame, ``_frd`` or ``body`` is
  the body Forward-Right-Down frame. Quaternions are ``(w, x, y, z)`` and rotate body FRD into
  NED, as PX4's ``q``.
- Units are in the names: ``_m``, ``_m_s``, ``_m_s2``, ``_rad``, ``_rad_s``, ``_s``, ``_us``.
- Every message starts with the same three header fields:

  ``seq``     publisher's sequence number on that key (gaps mean loss),
  ``t_us``    origin sample time in microseconds, in the clock of whoever sampled it (PX4's
              boot clock for vehicle data, the sim's clock for ground truth),
  ``pub_us``  host wall clock (``time.time_ns() // 1000``) when the sample was published, so any
              process on a time-synchronised host can measure latency.
  ``rx_us``   (optional, default 0) host wall clock when the px4_bridge received the MAVLink
              datagram that carried the sample; vehicle data only.

Thrust is normalised collective thrust 0..1 (PX4's ``thrust``) unless named ``thrust_body``,
the body-frame normalised thrust vector where upward thrust is negative z.
"""

from __future__ import annotations

import msgspec

from schemas.enums import LandedState

SCHEMA_VERSION = 1


class Message(msgspec.Struct, kw_only=True, omit_defaults=False, forbid_unknown_fields=False):
    """Base of every message: the common header."""

    seq: int = 0
    t_us: int = 0
    pub_us: int = 0
    # Host wall clock (µs) when the bridge received the MAVLink datagram this sample came in
    # (vehicle data only; 0 for everything not received from the autopilot link).
    rx_us: int = 0


class SeqGaps:
    """Messages lost in publishers' numbering: the one gap counter of every hop (the bridge's
    MAVLink and uORB streams and setpoints, the estimator's IMU, the controller's estimates).

    Counted per stream (a key, a sender, a source; at most ``max_streams`` are remembered, a
    stream beyond them is never counted). The first message of a stream loses nothing known; a
    repeat, an older number or a restarted publisher is not loss. ``modulo``: a numbering that
    wraps (MAVLink's uint8 sequence: 256), where a step back of more than half of it is not loss.
    A step forward of more than ``MAX_STEP`` is a renumbered stream, not that many lost (a corrupt
    or forged number, 2^64 - 1, once made the count overflow its message: tests/flight/test_fuzz.py)."""

    MAX_STEP = 1_000_000  # about 17 min of a 1 kHz stream lost at once: no link drops that and lives

    def __init__(self, modulo: int = 0, max_streams: int = 4096) -> None:
        self.modulo = modulo
        self.max_streams = max_streams
        self.gaps = 0
        self.received = 0
        self._last: dict = {}

    def update(self, seq: int, stream=None) -> int:
        """One message numbered ``seq`` on ``stream``; the messages lost just before it."""
        self.received += 1
        last = self._last.get(stream)
        if last is not None or len(self._last) < self.max_streams:
            self._last[stream] = seq
        if last is None:
            return 0
        if self.modulo:
            missing = (seq - last - 1) % self.modulo
            if missing > self.modulo // 2:
                return 0
        else:
            missing = seq - last - 1 if seq > last + 1 else 0
            if missing > self.MAX_STEP:
                return 0
        self.gaps += missing
        return missing

    def reset(self) -> None:
        """A new link: every stream starts afresh."""
        self._last.clear()


Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


# --- vehicle to stack -----------------------------------------------------------------------


class ImuSample(Message):
    """One IMU sample in body FRD .

    ``accel_m_s2`` is specific force (at rest level: about (0, 0, -9.81)), not acceleration.
    Clipping flags are bit masks, bit 0 = x, bit 1 = y, bit 2 = z.
    """

    accel_m_s2: Vec3
    gyro_rad_s: Vec3
    accel_dt_s: float
    gyro_dt_s: float
    accel_clipping: int = 0
    gyro_clipping: int = 0
    # Raw barometric altitude (AMSL, m) when the same sample carried one; NaN otherwise.
    pressure_alt_m: float = float("nan")
    temperature_c: float = float("nan")


class LocalPosition(Message):
    """PX4's local position estimate (LOCAL_POSITION_NED), the default altimeter source."""

    x_ned_m: float
    y_ned_m: float
    z_ned_m: float
    vx_ned_m_s: float
    vy_ned_m_s: float
    vz_ned_m_s: float
    xy_valid: bool = True
    z_valid: bool = True
    v_xy_valid: bool = True
    v_z_valid: bool = True
    # Increments when PX4 resets its z estimate (the estimator must absorb the step).
    z_reset_counter: int = 0


class BaroAltitude(Message):
    """Barometric altitude, converted to the local NED z (down) relative to the first sample."""

    pressure_alt_amsl_m: float
    z_ned_m: float
    reset_counter: int = 0


class GpsSample(Message):
    """The GPS receiver's own fix (MAVLink GPS_RAW_INT), not PX4's fused estimate. ``t_us`` is PX4's
    boot clock at reception when the message carries no time of its own (PX4 SITL sends 0)."""

    fix_type: int  # GPS_FIX_TYPE: 0-1 no fix, 2 2D, 3 3D, 4 DGPS, 5 RTK float, 6 RTK fixed
    lat_deg: float
    lon_deg: float
    alt_msl_m: float
    ground_speed_m_s: float
    course_rad: float  # course over ground, from north, clockwise; NaN when unknown
    h_acc_m: float = float("nan")
    v_acc_m: float = float("nan")
    vel_acc_m_s: float = float("nan")
    satellites: int = 0


class Px4Attitude(Message):
    """PX4's own attitude estimate (ATTITUDE + ATTITUDE_QUATERNION)."""

    q_wxyz: Quat
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    rollspeed_rad_s: float
    pitchspeed_rad_s: float
    yawspeed_rad_s: float


class LinkStats(msgspec.Struct, kw_only=True):
    """Health of the MAVLink link as the bridge sees it."""

    rates_hz: dict[str, float] = {}
    received: int = 0
    seq_gaps: int = 0
    parse_errors: int = 0
    reconnects: int = 0
    last_heartbeat_age_s: float = float("inf")
    # Estimated PX4 boot time expressed on the host wall clock (host_us - px4_us), from TIMESYNC.
    timesync_offset_us: int = 0
    timesync_rtt_us: int = 0


class SetpointSourceStats(msgspec.Struct, kw_only=True):
    """What the bridge's setpoint gate did with one source's setpoints (counts since the bridge
    started), and how late they arrive: ``arrival_age_ms`` is the median over the last setpoints of
    (bridge receive time - the setpoint's ``t_us``), i.e. the link's latency plus the clock offset
    between the two hosts. Skew is measured here, not trusted: the gate refuses a setpoint older
    than its deadline or ahead of the bridge's clock by more than its future allowance."""

    source: str
    forwarded: int = 0
    rejected: int = 0
    last_rejection: str = ""  # reason of the latest refusal ("stale", "other_source", ...)
    arrival_age_ms: float = float("nan")
    last_rx_age_s: float = float("inf")  # since the bridge last heard this source


class VehicleStatus(Message):
    """What the vehicle is doing, as reported by PX4 (HEARTBEAT, EXTENDED_SYS_STATE, SYS_STATUS)."""

    link_up: bool
    armed: bool = False
    nav_state: int = -1  # PX4's nav_state (schemas.enums.NavState); -1 unknown
    nav_state_name: str = "UNKNOWN"
    main_mode: int = 0
    sub_mode: int = 0
    base_mode: int = 0
    custom_mode: int = 0
    system_status: int = 0
    landed_state: LandedState = LandedState.UNDEFINED  # MAV_LANDED_STATE
    landed_state_name: str = "UNDEFINED"
    failsafe: bool = False
    # SYS_STATUS' MAV_SYS_STATUS_PREARM_CHECK health bit: PX4 would accept arming now.
    # None when the autopilot does not report it.
    prearm_ok: bool | None = None
    battery_remaining_pct: int = -1
    sysid: int = 0
    link: LinkStats = msgspec.field(default_factory=LinkStats)
    setpoints_forwarded: int = 0
    # Setpoints the bridge refused to send, by reason ("non_finite", "stale", ...).
    setpoint_rejections: dict[str, int] = {}
    # Per setpoint source (the ``source`` each setpoint names), what the gate did with its
    # setpoints; None when the bridge does not report it. The source that holds the vehicle is
    # ``setpoint_holder``.
    setpoint_sources: list[SetpointSourceStats] | None = None
    setpoint_holder: str = ""


class StatusText(Message):
    """A PX4 STATUSTEXT, chunks already joined."""

    severity: int
    severity_name: str
    text: str


class CommandAck(Message):
    """A raw COMMAND_ACK from PX4."""

    command: int
    result: int
    result_name: str
    progress: int = 0
    result_param2: int = 0


# --- stack internal -------------------------------------------------------------------------


class EstimatorHealth(msgspec.Struct, kw_only=True):
    initialised: bool = False
    healthy: bool = False
    reason: str = ""
    imu_steps: int = 0
    rejected_imu: dict[str, int] = {}
    accel_updates: int = 0
    accel_skipped: int = 0
    gated: dict[str, int] = {}
    alt_updates: int = 0
    alt_resets: int = 0
    time_since_alt_s: float = float("inf")
    # IMU gaps (time between samples > max dt), altimeter rejections by reason, the last step's
    # flag bits (services.estimator.models), divergence re-initialisations, altimeter source.
    imu_gaps: int = 0
    rejected_alt: dict[str, int] = {}
    flags: int = 0
    diverged: int = 0
    alt_source: str = ""
    # PX4 clock restarts (reboots) seen, re-initialisations after an IMU gap > max_gap_s, and the
    # altimeter noise scale in use (variance used / configured, >= 1)
    clock_resets: int = 0
    gap_reinits: int = 0
    alt_noise_scale: float = 1.0  # unused since the default model's vertical channel (kept for old readers)
    # default model: the vertical channel runs on the thrust model (else on the accelerometer),
    # and is held on the take-off ground (before the first take-off)
    thrust_model: bool = False
    ground_lock: bool = False
    # the altimeter gated persistently (alt_jumps), and of those in thrust mode the ones whose
    # innovation drifted: the model's speed was wrong (a touchdown the accelerometer did not show)
    alt_jumps: int = 0
    alt_speed_errors: int = 0
    thrust_gain_relearns: int = 0  # the thrust model's gain replaced by the one the accelerometer shows


class HorizontalHealth(msgspec.Struct, kw_only=True):
    """The estimator's horizontal channel (north/east position and velocity from GPS, the IMU and
    the thrust/drag model). ``valid``: fused and within its bound, the controller may fly it;
    ``coasting_s``: since the last GPS fix fused (the position then drifts within ``pos_std_m``)."""

    valid: bool = False
    coasting_s: float = float("inf")
    pos_std_m: float = float("inf")
    vel_std_m_s: float = float("inf")
    gps_fused: int = 0
    gps_rejected: dict[str, int] = {}  # by reason ("jump", "invalid", "no_fix", ...)
    gps_resets: int = 0  # re-anchored on GPS after a long coast or a persistent disagreement


class VehicleIdentity(msgspec.Struct, kw_only=True):
    """What the estimator has learnt of the vehicle in flight (NaN until it knows)."""

    hover_thrust: float = float("nan")  # normalised collective that holds the vehicle
    thrust_gain_m_s2: float = float("nan")  # acceleration per unit of normalised collective
    motor_tau_s: float = float("nan")
    drag_z_1_s: float = float("nan")  # vertical linear drag per unit mass
    drag_xy_1_s: float = float("nan")  # horizontal linear drag per unit mass
    thrust_to_weight: float = float("nan")
    converged: bool = False


class EstimatorState(Message):
    """The EKF's estimate. ``t_us`` is the origin time of the IMU sample it used; ``imu_rx_us`` and
    ``imu_pub_us`` are that sample's ``rx_us`` and ``pub_us`` (the loop's trace, see
    AttitudeSetpoint). The covariance is published on its own key (EstimatorCovariance, 10 Hz), to
    keep this message lean at the IMU rate; ``covariance`` here stays empty."""

    model: str
    roll_rad: float
    pitch_rad: float
    yaw_rate_rad_s: float
    z_ned_m: float
    vz_ned_m_s: float
    accel_bias_z_m_s2: float = 0.0
    state_names: list[str] = []
    state: list[float] = []
    # Row-major n x n.
    covariance: list[float] = []
    # Latest innovation per measurement ("accel_x", "accel_y", "gyro_z", "alt") in its unit.
    innovations: dict[str, float] = {}
    health: EstimatorHealth = msgspec.field(default_factory=EstimatorHealth)
    # Latest normalised innovation squared ("accel" 2 dof, "gyro_z", "alt"); NaN when not fused.
    nis: dict[str, float] = {}
    imu_rx_us: int = 0
    imu_pub_us: int = 0
    # The heading the estimator uses (rad from north) and its horizontal channel, NED about its
    # origin (the first GPS fix fused): NaN until GPS has been fused.
    yaw_rad: float = float("nan")
    x_ned_m: float = float("nan")
    y_ned_m: float = float("nan")
    vx_ned_m_s: float = float("nan")
    vy_ned_m_s: float = float("nan")
    # The horizontal force per unit mass that the thrust's tilt does not make (wind and drag): the
    # tilt must cancel it to hold. And the wind it implies (through the identified drag).
    ext_accel_x_ned_m_s2: float = 0.0
    ext_accel_y_ned_m_s2: float = 0.0
    wind_x_ned_m_s: float = float("nan")
    wind_y_ned_m_s: float = float("nan")
    horizontal: HorizontalHealth = msgspec.field(default_factory=HorizontalHealth)
    vehicle: VehicleIdentity = msgspec.field(default_factory=VehicleIdentity)


class EstimatorCovariance(Message):
    """The filter's covariance at the estimate of the same ``t_us`` (row-major n x n, the order of
    ``state_names``); published at a slower rate than the estimate."""

    model: str
    state_names: list[str] = []
    covariance: list[float] = []


class AttitudeSetpoint(Message):
    """To SET_ATTITUDE_TARGET. Exactly one of ``thrust`` and ``thrust_body`` is set.

    ``t_us`` is the host wall clock (µs) at which the setpoint was computed; the bridge drops
    setpoints older than its deadline or from the future.
    """

    q_wxyz: Quat
    thrust: float | None = None
    thrust_body: Vec3 | None = None
    # PX4 time (us) of the IMU sample whose estimate this setpoint answers; 0 when it answers none
    # (the idle stream). The estimator's thrust model places the command on PX4's clock with it.
    sample_t_us: int = 0
    # The loop's trace (host wall clock, µs; 0 on the idle stream): when the bridge received that
    # IMU sample's datagram and published it, and when the estimate was published. With this
    # message's own ``pub_us`` and the bridge's send time they make the loop's hops (LoopLatency).
    sample_rx_us: int = 0
    sample_pub_us: int = 0
    estimate_pub_us: int = 0
    # Optional body rates feed-forward (rad/s); None means "ignore".
    body_rates_frd_rad_s: Vec3 | None = None
    # who computed it (the controller's identity and Zenoh session): the bridge's gate keeps each
    # source's stream apart and lets one source at a time hold the vehicle
    source: str = ""


class LatencyStats(msgspec.Struct, kw_only=True):
    """One hop's latency over a span of setpoints (µs; all 0 when ``n`` is 0)."""

    n: int = 0
    p50_us: int = 0
    p99_us: int = 0
    max_us: int = 0


# The control loop's hops, in loop order (LoopLatency's keys): what each measures
LOOP_HOPS = {
    "bridge_in": "the IMU datagram received -> ImuSample published (px4_bridge)",
    "estimator": "ImuSample published -> EstimatorState published (the Zenoh hop + the estimator)",
    "controller": "EstimatorState published -> AttitudeSetpoint published (the Zenoh hop + the controller)",
    "bridge_out": "AttitudeSetpoint published -> the setpoint's datagram sent (the Zenoh hop + px4_bridge)",
    "total": "the IMU datagram received -> the setpoint answering it sent (one clock: the bridge's)",
}


class LoopLatency(Message):
    """The control loop's latency, measured by px4_bridge on every attitude setpoint it sends that
    answers an IMU sample (its trace fields). ``window`` is the last ``window_s``, ``flight`` every
    traced setpoint since the bridge started (10 µs resolution). The hops between processes are
    differences of two hosts' clocks (meaningful on time-synchronised hosts); ``total`` is the
    bridge's clock alone. ``skewed``: hops that came out negative (clocks apart), counted as 0."""

    window_s: float = 1.0
    window: dict[str, LatencyStats] = {}
    flight: dict[str, LatencyStats] = {}
    traced: int = 0
    untraced: int = 0
    skewed: int = 0


class PositionSetpoint(Message):
    """To SET_POSITION_TARGET_LOCAL_NED (LOCAL_NED frame). ``t_us`` as for AttitudeSetpoint."""

    x_ned_m: float
    y_ned_m: float
    z_ned_m: float
    yaw_rad: float = 0.0
    vx_ned_m_s: float | None = None
    vy_ned_m_s: float | None = None
    vz_ned_m_s: float | None = None
    source: str = ""  # as for AttitudeSetpoint


class VehicleCommandRequest(Message):
    """A request to the bridge's command queryable.

    ``command``: "arm", "disarm", "set_mode", "land", "get_param", "set_param".
    ``mode``: for set_mode, a PX4 mode name ("OFFBOARD", "HOLD", "LAND", "RETURN", "POSCTL", ...).
    """

    command: str
    mode: str | None = None
    force: bool = False
    # a forced disarm while PX4 is not landed drops the vehicle: refused unless an operator asks
    # (on the operator command key) with this set
    in_air: bool = False
    # who asks, as the asker names itself (logged; the key asked on is what is authenticated)
    requester: str = ""
    param_name: str | None = None
    param_value: float | None = None
    timeout_s: float = 3.0


class VehicleCommandResult(Message):
    """The bridge's final answer to a VehicleCommandRequest."""

    command: str
    ok: bool
    # MAV_RESULT of the final ack, -1 when none came (timeout) or the request never left.
    result: int = -1
    result_name: str = "NONE"
    message: str = ""
    acks: list[int] = []
    status_texts: list[str] = []
    attempts: int = 0
    elapsed_s: float = 0.0
    param_value: float | None = None


class ControllerStatus(Message):
    """The offboard sequencer's phase and why it is there."""

    phase: str
    reason: str = ""
    retry: int = 0
    max_retries: int = 0
    mission_step: int = -1
    mission_step_name: str = ""
    z_setpoint_ned_m: float = float("nan")  # in the frame of whoever flies (our estimate, or PX4's)
    vz_setpoint_ned_m_s: float = float("nan")
    thrust: float = float("nan")
    hover_thrust: float = float("nan")
    # the mission step's altitude above the take-off point (m, up), whatever frame flies it
    altitude_setpoint_m: float = float("nan")
    # the mission's horizontal point, north / east of the take-off point (m), whoever flies it; and
    # where our horizontal hold takes its position from: "estimate" (ours), "px4_local_position"
    # (EKF2's, the declared fallback), or "" (no hold: level)
    north_setpoint_m: float = float("nan")
    east_setpoint_m: float = float("nan")
    horizontal_source: str = ""
    # who flies: "attitude" (our cascade) or "position" (PX4's own position controller)
    setpoint_kind: str = "attitude"
    nav_state_name: str = "UNKNOWN"
    armed: bool = False
    done: bool = False
    success: bool = False


class GroundTruth(Message):
    """The simulator's true state (for evaluation and plots only; never used in the loop): the
    project's sim (``sim/ground_truth``) or PX4 SIH's HIL_STATE_QUATERNION (``px4/ground_truth``),
    NED relative to the simulator's ground origin (z = 0 on the ground). A quantity the simulator
    does not report is NaN."""

    position_ned_m: Vec3
    velocity_ned_m_s: Vec3
    q_wxyz: Quat
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    angular_velocity_frd_rad_s: Vec3
    specific_force_frd_m_s2: Vec3
    motor_thrust_n: tuple[float, float, float, float]
    on_ground: bool
    nav_state_name: str = ""
    armed: bool = False


class ServiceStatus(Message):
    """Each service's own health, published about once a second."""

    service: str
    state: str  # "starting", "running", "degraded", "stopping"
    detail: str = ""
    # the identity it authenticated as on the mesh; "" on an open mesh (no credentials)
    identity: str = ""
    # Decoding rejections by key and reason; service-specific counters.
    rejected: dict[str, int] = {}
    counters: dict[str, float] = {}


ALL_MESSAGES: tuple[type[Message], ...] = (
    ImuSample,
    LocalPosition,
    BaroAltitude,
    GpsSample,
    Px4Attitude,
    VehicleStatus,
    StatusText,
    CommandAck,
    EstimatorState,
    EstimatorCovariance,
    AttitudeSetpoint,
    LoopLatency,
    PositionSetpoint,
    VehicleCommandRequest,
    VehicleCommandResult,
    ControllerStatus,
    GroundTruth,
    ServiceStatus,
)
