"""PX4's uORB samples (from its Zenoh module) into the stack's messages. Pure: no sessions; the
shell hands in each sample's key, payload, attachment and receive time.

Each out-key names its type and the type's RIHS01 hash. A key is looked up once: an unknown type,
a hash other than our definition's (a PX4 of another message version) or a topic we do not use
is remembered and every later sample on it counted, never decoded. A payload that does not decode
(bad header, truncated) is counted as malformed. Nothing is published from a rejected sample.

What becomes what (PX4 v1.17 msg definitions, checked in under msg/):

- sensor_combined -> ImuSample (body FRD; the gyro's time is the sample's ``t_us``);
- vehicle_air_data -> BaroAltitude (``baro_alt_meter`` AMSL; a new ``calibration_count`` is a
  step of the barometer's origin: the altimeter reset counter moves);
- vehicle_attitude -> Px4Attitude (its rates from the newest sensor_combined gyro);
- vehicle_local_position -> LocalPosition;
- vehicle_status, vehicle_land_detected -> the vehicle state (VehicleStatus);
- vehicle_command_ack -> CommandAck, and the command transactions' verdicts;
- vehicle_gps_position -> GpsSample (the receiver's fix, as GPS_RAW_INT carries it: accuracies from
  eph, epv and s_variance_m_s; nothing without a 3D fix);
- vehicle_attitude_groundtruth + vehicle_local_position_groundtruth (SIH's truth) -> GroundTruth.

PX4's clock: every message's ``timestamp`` is PX4's boot clock (µs); the offset from the host's
wall clock is the smallest (receive time - PX4 time) seen over the last seconds (one-way delay
at its least), restarted when PX4's clock goes back (a reboot).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from schemas.enums import LandedState
from schemas.frames import attitude
from schemas.messages import CommandAck, GpsSample, GroundTruth, ImuSample, LocalPosition, Px4Attitude, SeqGaps
from services.px4 import mavlink as mav
from services.px4 import modes
from services.px4.clock import Px4Clock
from services.px4_bridge.samples import BaroConverter, ImuTiming

from .codec import Codec, Registry
from .errors import UorbError
from .keys import parse_attachment, parse_key

NAN = float("nan")
GROUND_STILL_M_S = 1e-4  # SIH's truth at rest on its ground (measured: ~1e-8 m/s)
# PX4's clock from the least delayed sample of the last 5 s: nothing of PX4's (a zenoh-pico client)
# answers TIMESYNC
OFFSET_WINDOW_US = 5_000_000

# vehicle_status.arming_state (msg/VehicleStatus.msg)
ARMING_STATE_ARMED = Registry.default().msgdef("VehicleStatus").constants["ARMING_STATE_ARMED"]

# the topics the bridge reads, with their types
TOPICS = {
    "sensor_combined": "SensorCombined",
    "vehicle_air_data": "VehicleAirData",
    "vehicle_attitude": "VehicleAttitude",
    "vehicle_local_position": "VehicleLocalPosition",
    "vehicle_status": "VehicleStatus",
    "vehicle_land_detected": "VehicleLandDetected",
    "vehicle_command_ack": "VehicleCommandAck",
    "vehicle_gps_position": "SensorGps",
    "vehicle_attitude_groundtruth": "VehicleAttitude",
    "vehicle_local_position_groundtruth": "VehicleLocalPosition",
}
# what the bridge reads that PX4's Zenoh module does not publish by default (added at its start:
# services/px4/sitl.py start_zenoh): the barometer, and SIH's ground truth (reports only)
EXTRA_PUBLISHERS = ("vehicle_air_data", "vehicle_attitude_groundtruth", "vehicle_local_position_groundtruth")


@dataclass
class Px4UorbState:
    """What PX4 says about itself over uORB, in the MAVLink terms the rest of the bridge uses."""

    seen: bool = False
    system_id: int = 0
    armed: bool = False
    nav_state: int = -1
    failsafe: bool = False
    prearm_ok: bool | None = None
    landed: bool = True
    maybe_landed: bool = False

    @property
    def base_mode(self) -> int:
        return modes.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (modes.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)

    @property
    def custom_mode(self) -> int:
        return modes.pack_custom_mode(*modes.NAV_STATE_TO_MODE.get(self.nav_state, (0, 0)))

    @property
    def system_status(self) -> int:
        """As PX4's HEARTBEAT stream says it (src/modules/mavlink/streams/HEARTBEAT.hpp)."""
        if not self.armed:
            return mav.MAV_STATE_STANDBY
        return mav.MAV_STATE_CRITICAL if self.failsafe else mav.MAV_STATE_ACTIVE

    @property
    def landed_state(self) -> LandedState:
        """As EXTENDED_SYS_STATE says it (src/modules/mavlink/streams/EXTENDED_SYS_STATE.hpp):
        landed is on the ground; in air, landing in a landing mode, taking off in Takeoff."""
        if not self.seen:
            return LandedState.UNDEFINED
        if self.landed:
            return LandedState.ON_GROUND
        if self.nav_state in modes.LANDING_NAV_STATES:
            return LandedState.LANDING
        if self.nav_state == modes.NAV_AUTO_TAKEOFF:
            return LandedState.TAKEOFF
        return LandedState.IN_AIR

    def key(self) -> tuple:
        return (self.armed, self.nav_state, self.failsafe, self.prearm_ok, self.landed_state)


@dataclass
class Event:
    """What the shell acts on besides publishing: "status" (the vehicle state changed), "ack"
    (command, result, for the command transactions), "reboot" (PX4's clock went back)."""

    kind: str
    command: int = 0
    result: int = 0


@dataclass
class Inbound:
    """Samples in, (topic, message) out through ``publish``; rejections counted in ``stats``."""

    registry: Registry = field(default_factory=Registry.default)
    our_system: int = 245
    our_component: int = 190
    state: Px4UorbState = field(default_factory=Px4UorbState)
    clock: Px4Clock = field(default_factory=lambda: Px4Clock(offset_window_us=OFFSET_WINDOW_US))
    imu_timing: ImuTiming = field(default_factory=ImuTiming)

    def __post_init__(self) -> None:
        self._keys: dict[str, tuple[str, Codec] | str] = {}  # key -> (topic, codec) or why it is refused
        self.stats = {"samples": 0, "malformed": 0, "unknown_type": 0, "hash_mismatch": 0, "unused_topic": 0,
                      "bad_key": 0, "seq_gaps": 0, "acks_other": 0}
        self.rates: dict[str, int] = {}  # samples per topic
        self.refused: dict[str, str] = {}  # key -> why (logged once by the shell)
        self.baro = BaroConverter()
        self._baro_cal: int | None = None
        self._gyro = (NAN, NAN, NAN)
        self._truth_att: dict | None = None
        self._seq = SeqGaps()
        self.last_status_rx_us = 0

    # --- keys -----------------------------------------------------------------------------------

    def _lookup(self, key: str) -> tuple[str, Codec] | str:
        got = self._keys.get(key)
        if got is not None:
            return got
        try:
            tk = parse_key(key)
            if tk.topic not in TOPICS:
                got, why = "unused_topic", f"topic {tk.topic} is not one the bridge reads"
            elif TOPICS[tk.topic] != tk.type_name:
                got, why = "unknown_type", f"{tk.topic} carries {tk.type_name}, not {TOPICS[tk.topic]}"
            else:
                got = (tk.topic, self.registry.codec(tk.type_name, tk.hash))
                why = ""
        except UorbError as exc:
            name = type(exc).__name__
            got = {"HashMismatch": "hash_mismatch", "UnknownType": "unknown_type"}.get(name, "bad_key")
            why = str(exc)
        if isinstance(got, str) and got != "unused_topic":
            self.refused[key] = why
        if len(self._keys) < 4096:  # a flood of made-up keys cannot grow this without bound
            self._keys[key] = got
        return got

    # --- one sample -----------------------------------------------------------------------------

    def sample(self, key: str, payload: bytes, attachment: bytes | None, rx_us: int, publish) -> list[Event]:
        got = self._lookup(key)
        stats = self.stats
        if isinstance(got, str):
            stats[got] += 1
            return []
        topic, codec = got
        try:
            d = codec.decode(payload)
        except UorbError:
            stats["malformed"] += 1
            return []
        stats["samples"] += 1
        self.rates[topic] = self.rates.get(topic, 0) + 1
        if attachment is not None:
            self._count_seq(key, attachment)
        events: list[Event] = []
        t_us = int(d["timestamp"])
        if t_us > 0 and self.clock.observe(t_us, rx_us):
            events.append(Event("reboot"))
        handler = _HANDLERS[topic]
        handler(self, d, t_us, rx_us, publish, events)
        return events

    def _count_seq(self, key: str, attachment: bytes) -> None:
        """Samples lost between PX4 and us: each publisher numbers its own samples (PX4 gives all of
        them one GID, so they are told apart by key; only keys we decode get here)."""
        try:
            a = parse_attachment(attachment)
        except UorbError:
            return
        self.stats["seq_gaps"] += self._seq.update(a.sequence, key)

    # --- per topic ------------------------------------------------------------------------------

    def _imu(self, d: dict, t_us: int, rx_us: int, publish, events: list) -> None:
        dt = self.imu_timing.dt_s(t_us)
        if dt is None:
            return
        g = d["gyro_rad"]
        a = d["accelerometer_m_s2"]
        self._gyro = (g[0], g[1], g[2])
        gyro_dt = d["gyro_integral_dt"] * 1e-6 or dt
        accel_dt = d["accelerometer_integral_dt"] * 1e-6 or dt
        publish("imu", ImuSample(t_us=t_us, rx_us=rx_us, accel_m_s2=(a[0], a[1], a[2]), gyro_rad_s=self._gyro,
                                 accel_dt_s=accel_dt, gyro_dt_s=gyro_dt, accel_clipping=d["accelerometer_clipping"],
                                 gyro_clipping=d["gyro_clipping"]))

    def _air_data(self, d: dict, t_us: int, rx_us: int, publish, events: list) -> None:
        cal = d["calibration_count"]
        if self._baro_cal is not None and cal != self._baro_cal:
            self.baro.recalibrated()
        self._baro_cal = cal
        msg = self.baro.convert(d["timestamp_sample"] or t_us, d["baro_alt_meter"], rx_us)
        if msg is not None:
            publish("baro", msg)

    def _attitude(self, d: dict, t_us: int, rx_us: int, publish, events: list) -> None:
        quat, roll, pitch, yaw = attitude(*d["q"])
        p, q, r = self._gyro
        publish("attitude", Px4Attitude(t_us=d["timestamp_sample"] or t_us, rx_us=rx_us, q_wxyz=quat,
                                        roll_rad=roll, pitch_rad=pitch, yaw_rad=yaw, rollspeed_rad_s=p,
                                        pitchspeed_rad_s=q, yawspeed_rad_s=r))

    def _local_position(self, d: dict, t_us: int, rx_us: int, publish, events: list) -> None:
        publish("local_position", LocalPosition(
            t_us=d["timestamp_sample"] or t_us, rx_us=rx_us, x_ned_m=d["x"], y_ned_m=d["y"], z_ned_m=d["z"],
            vx_ned_m_s=d["vx"], vy_ned_m_s=d["vy"], vz_ned_m_s=d["vz"], xy_valid=d["xy_valid"],
            z_valid=d["z_valid"], v_xy_valid=d["v_xy_valid"], v_z_valid=d["v_z_valid"],
            z_reset_counter=d["z_reset_counter"]))

    def _status(self, d: dict, t_us: int, rx_us: int, publish, events: list) -> None:
        st = self.state
        before = st.key() if st.seen else None
        st.seen = True
        st.system_id = d["system_id"]
        st.armed = d["arming_state"] == ARMING_STATE_ARMED
        st.nav_state = d["nav_state"]
        st.failsafe = d["failsafe"]
        st.prearm_ok = d["pre_flight_checks_pass"]
        self.last_status_rx_us = rx_us
        events.append(Event("status" if st.key() != before else "heartbeat"))

    def _land_detected(self, d: dict, t_us: int, rx_us: int, publish, events: list) -> None:
        st = self.state
        before = st.key()
        st.landed, st.maybe_landed = d["landed"], d["maybe_landed"]
        if st.seen and st.key() != before:
            events.append(Event("status"))

    def _ack(self, d: dict, t_us: int, rx_us: int, publish, events: list) -> None:
        # PX4 publishes every ack on this topic, its modules' own included: ours are addressed to us
        if d["target_system"] != self.our_system or d["target_component"] != self.our_component:
            self.stats["acks_other"] += 1
            return
        command, result = d["command"], d["result"]
        publish("command_ack", CommandAck(t_us=t_us, rx_us=rx_us, command=command, result=result,
                                          result_name=mav.RESULT_NAMES.get(result, f"RESULT_{result}"),
                                          progress=d["result_param1"]))
        events.append(Event("ack", command, result))

    def _gps(self, d: dict, t_us: int, rx_us: int, publish, events: list) -> None:
        if d["fix_type"] < 3:
            return

        def acc(v: float) -> float:
            return v if v > 0 else NAN

        publish("gps", GpsSample(
            t_us=d["timestamp_sample"] or t_us, rx_us=rx_us, fix_type=d["fix_type"], lat_deg=d["latitude_deg"],
            lon_deg=d["longitude_deg"], alt_msl_m=d["altitude_msl_m"], ground_speed_m_s=d["vel_m_s"],
            course_rad=d["cog_rad"], h_acc_m=acc(d["eph"]), v_acc_m=acc(d["epv"]), vel_acc_m_s=acc(d["s_variance_m_s"]),
            satellites=d["satellites_used"]))

    def _truth_attitude(self, d: dict, t_us: int, rx_us: int, publish, events: list) -> None:
        self._truth_att = d

    def _truth_position(self, d: dict, t_us: int, rx_us: int, publish, events: list) -> None:
        att = self._truth_att
        if att is None:
            return
        q, roll, pitch, yaw = attitude(*att["q"])
        vel = (d["vx"], d["vy"], d["vz"])
        zpos = d["z"]
        st = self.state
        publish("ground_truth", GroundTruth(
            t_us=t_us, rx_us=rx_us, position_ned_m=(d["x"], d["y"], zpos), velocity_ned_m_s=vel,
            q_wxyz=q, roll_rad=roll, pitch_rad=pitch, yaw_rad=yaw,
            angular_velocity_frd_rad_s=(NAN, NAN, NAN), specific_force_frd_m_s2=(NAN, NAN, NAN),
            motor_thrust_n=(NAN, NAN, NAN, NAN),
            # SIH's ground stops the vehicle dead (as for HIL_STATE_QUATERNION, convert.py); here the
            # speed is float noise of 1e-8 m/s, not 0 (the position comes from SIH's geodetic one)
            on_ground=max(abs(v) for v in vel) < GROUND_STILL_M_S and zpos > -0.5,
            nav_state_name=modes.nav_state_name(st.nav_state) if st.seen else "", armed=st.armed))


_HANDLERS = {
    "sensor_combined": Inbound._imu,
    "vehicle_air_data": Inbound._air_data,
    "vehicle_attitude": Inbound._attitude,
    "vehicle_local_position": Inbound._local_position,
    "vehicle_status": Inbound._status,
    "vehicle_land_detected": Inbound._land_detected,
    "vehicle_command_ack": Inbound._ack,
    "vehicle_gps_position": Inbound._gps,
    "vehicle_attitude_groundtruth": Inbound._truth_attitude,
    "vehicle_local_position_groundtruth": Inbound._truth_position,
}
assert set(_HANDLERS) == set(TOPICS)
