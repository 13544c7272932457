"""PX4's MAVLink vocabulary, shared by the bridge and the sim's emulated autopilot: the dialect,
constants and names, and the few encodings pymavlink does not do for us.

MAVLink 2, dialect ``common`` (everything PX4's offboard interface needs is in it). pymavlink
2.4.50's bundled common.xml lacks the ``thrust_body`` extension of SET_ATTITUDE_TARGET that PX4
reads when type_mask has THRUST_BODY_SET (32), so :func:`pack_set_attitude_target` writes the
extended payload itself (extensions are outside the CRC extra, which stays 49), and
:func:`unpack_set_attitude_target` reads it back from the raw bytes for peers and tests.

PX4 encodes integer parameters byte-wise in PARAM_VALUE / PARAM_SET's float field; the helpers
here keep the raw 4 bytes so no float conversion can alter a bit pattern.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Sequence

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink

from schemas.enums import LandedState
from services.px4 import modes as _modes

MAVLink = mavlink.MAVLink
MAVError = mavlink.MAVError

# ids used on the hot path (plain ints, no attribute lookups there)
MSG_HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT
MSG_SYS_STATUS = mavlink.MAVLINK_MSG_ID_SYS_STATUS
MSG_PARAM_VALUE = mavlink.MAVLINK_MSG_ID_PARAM_VALUE
MSG_ATTITUDE = mavlink.MAVLINK_MSG_ID_ATTITUDE
MSG_ATTITUDE_QUATERNION = mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
MSG_LOCAL_POSITION_NED = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
MSG_HIGHRES_IMU = mavlink.MAVLINK_MSG_ID_HIGHRES_IMU
MSG_TIMESYNC = mavlink.MAVLINK_MSG_ID_TIMESYNC
MSG_ALTITUDE = mavlink.MAVLINK_MSG_ID_ALTITUDE
MSG_EXTENDED_SYS_STATE = mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
MSG_STATUSTEXT = mavlink.MAVLINK_MSG_ID_STATUSTEXT
MSG_COMMAND_LONG = mavlink.MAVLINK_MSG_ID_COMMAND_LONG
MSG_COMMAND_ACK = mavlink.MAVLINK_MSG_ID_COMMAND_ACK
MSG_ODOMETRY = mavlink.MAVLINK_MSG_ID_ODOMETRY
MSG_GPS_RAW_INT = mavlink.MAVLINK_MSG_ID_GPS_RAW_INT
MSG_HIL_STATE_QUATERNION = mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION
MSG_GLOBAL_POSITION_INT = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
MSG_HOME_POSITION = mavlink.MAVLINK_MSG_ID_HOME_POSITION
MSG_SET_ATTITUDE_TARGET = mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET
MSG_SET_POSITION_TARGET_LOCAL_NED = mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
MSG_SET_POSITION_TARGET_GLOBAL_INT = mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT
MSG_PARAM_SET = mavlink.MAVLINK_MSG_ID_PARAM_SET
MSG_PARAM_REQUEST_READ = mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ

MAV_TYPE_GCS = mavlink.MAV_TYPE_GCS
MAV_TYPE_ONBOARD_CONTROLLER = mavlink.MAV_TYPE_ONBOARD_CONTROLLER
MAV_AUTOPILOT_PX4 = mavlink.MAV_AUTOPILOT_PX4
MAV_AUTOPILOT_INVALID = mavlink.MAV_AUTOPILOT_INVALID
MAV_STATE_ACTIVE = mavlink.MAV_STATE_ACTIVE
MAV_STATE_CRITICAL = mavlink.MAV_STATE_CRITICAL
MAV_STATE_EMERGENCY = mavlink.MAV_STATE_EMERGENCY
MAV_STATE_FLIGHT_TERMINATION = mavlink.MAV_STATE_FLIGHT_TERMINATION
MAV_COMP_ID_AUTOPILOT1 = mavlink.MAV_COMP_ID_AUTOPILOT1
MAV_COMP_ID_MISSIONPLANNER = mavlink.MAV_COMP_ID_MISSIONPLANNER
MAV_COMP_ID_ONBOARD_COMPUTER = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
MAV_FRAME_LOCAL_NED = mavlink.MAV_FRAME_LOCAL_NED
MAV_SYS_STATUS_PREARM_CHECK = mavlink.MAV_SYS_STATUS_PREARM_CHECK  # SYS_STATUS bit: PX4 would arm now

MAV_CMD_DO_SET_MODE = mavlink.MAV_CMD_DO_SET_MODE  # 176
MAV_CMD_COMPONENT_ARM_DISARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM  # 400
MAV_CMD_NAV_LAND = mavlink.MAV_CMD_NAV_LAND  # 21
MAV_CMD_SET_MESSAGE_INTERVAL = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL  # 511
ARM_FORCE_MAGIC = 21196.0

MAV_PARAM_TYPE_INT32 = mavlink.MAV_PARAM_TYPE_INT32  # 6
MAV_PARAM_TYPE_REAL32 = mavlink.MAV_PARAM_TYPE_REAL32  # 9

MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_FAILED = 4
MAV_RESULT_IN_PROGRESS = 5
MAV_RESULT_CANCELLED = 6

RESULT_NAMES: dict[int, str] = {
    0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
    5: "IN_PROGRESS", 6: "CANCELLED", 7: "COMMAND_LONG_ONLY", 8: "COMMAND_INT_ONLY",
    9: "COMMAND_UNSUPPORTED_MAV_FRAME",
}
SEVERITY_NAMES: dict[int, str] = {
    0: "EMERGENCY", 1: "ALERT", 2: "CRITICAL", 3: "ERROR", 4: "WARNING", 5: "NOTICE", 6: "INFO",
    7: "DEBUG",
}
LANDED_STATE_NAMES: dict[int, str] = {s.value: s.name for s in LandedState}
COMMAND_NAMES: dict[int, str] = {
    MAV_CMD_DO_SET_MODE: "MAV_CMD_DO_SET_MODE",
    MAV_CMD_COMPONENT_ARM_DISARM: "MAV_CMD_COMPONENT_ARM_DISARM",
    MAV_CMD_NAV_LAND: "MAV_CMD_NAV_LAND",
    MAV_CMD_SET_MESSAGE_INTERVAL: "MAV_CMD_SET_MESSAGE_INTERVAL",
}

# HIGHRES_IMU.fields_updated bits
HIGHRES_ABS_PRESSURE = 1 << 9
HIGHRES_PRESSURE_ALT = 1 << 11
HIGHRES_TEMPERATURE = 1 << 12

# SET_ATTITUDE_TARGET type_mask bits
ATT_IGNORE_ROLL_RATE = 1
ATT_IGNORE_PITCH_RATE = 2
ATT_IGNORE_YAW_RATE = 4
ATT_THRUST_BODY_SET = 32
ATT_IGNORE_THROTTLE = 64
ATT_IGNORE_ATTITUDE = 128

# SET_POSITION_TARGET_LOCAL_NED type_mask bits
POS_IGNORE_X, POS_IGNORE_Y, POS_IGNORE_Z = 1, 2, 4
POS_IGNORE_VX, POS_IGNORE_VY, POS_IGNORE_VZ = 8, 16, 32
POS_IGNORE_AX, POS_IGNORE_AY, POS_IGNORE_AZ = 64, 128, 256
POS_FORCE_SET = 512
POS_IGNORE_YAW = 1024
POS_IGNORE_YAW_RATE = 2048
POS_TYPE_MASK_POSITION_YAW = 2552  # position + yaw only

_SAT_CRC_EXTRA = mavlink.MAVLink_set_attitude_target_message.crc_extra
_SAT_EXT = struct.Struct("<I4fffffBBB3f")  # base 39 bytes + thrust_body[3]
_PARAM_SET = struct.Struct("<4sBB16sB")
_PARAM_SET_CRC_EXTRA = mavlink.MAVLink_param_set_message.crc_extra


def pack_set_attitude_target(
    mav: MAVLink,
    time_boot_ms: int,
    target_system: int,
    target_component: int,
    type_mask: int,
    q: Sequence[float],
    body_rates: Sequence[float],
    thrust: float,
    thrust_body: Sequence[float] = (0.0, 0.0, 0.0),
) -> bytes:
    """One SET_ATTITUDE_TARGET frame (MAVLink 2, with the thrust_body extension)."""
    msg = mavlink.MAVLink_set_attitude_target_message(
        time_boot_ms, target_system, target_component, type_mask, list(q), body_rates[0], body_rates[1],
        body_rates[2], thrust,
    )
    payload = _SAT_EXT.pack(
        time_boot_ms & 0xFFFFFFFF, q[0], q[1], q[2], q[3], body_rates[0], body_rates[1], body_rates[2], thrust,
        target_system, target_component, type_mask, thrust_body[0], thrust_body[1], thrust_body[2],
    )
    return msg._pack(mav, _SAT_CRC_EXTRA, payload)


def raw_header(buf: bytes | bytearray) -> tuple[int, int, int] | None:
    """(seq, sysid, compid) from a packed message's own bytes: for messages pymavlink could not
    decode (not in its dialect), whose ``_header`` it leaves empty but whose sequence number the
    sender spent all the same. None when ``buf`` is no MAVLink frame."""
    if len(buf) >= 10 and buf[0] == 0xFD:
        return buf[4], buf[5], buf[6]
    if len(buf) >= 6 and buf[0] == 0xFE:
        return buf[2], buf[3], buf[4]
    return None


def payload_of(msg: mavlink.MAVLink_message) -> bytes:
    """The (untruncated-as-received) payload bytes of a parsed message."""
    buf = msg.get_msgbuf()
    hdr = 10 if buf[0] == 0xFD else 6
    return bytes(buf[hdr : hdr + msg._header.mlen])


def unpack_set_attitude_target(msg: mavlink.MAVLink_message) -> dict:
    """All fields of a parsed SET_ATTITUDE_TARGET including thrust_body (zeros if absent)."""
    raw = payload_of(msg).ljust(_SAT_EXT.size, b"\x00")[: _SAT_EXT.size]
    v = _SAT_EXT.unpack(raw)
    return {
        "time_boot_ms": v[0], "q": v[1:5], "body_roll_rate": v[5], "body_pitch_rate": v[6],
        "body_yaw_rate": v[7], "thrust": v[8], "target_system": v[9], "target_component": v[10],
        "type_mask": v[11], "thrust_body": v[12:15],
    }


def param_id_bytes(name: str) -> bytes:
    return name.encode("ascii")[:16]


def encode_param_value(value: float, param_type: int) -> bytes:
    """The 4 raw bytes of a parameter value as PX4 puts them in the float field (byte-wise)."""
    if param_type == MAV_PARAM_TYPE_INT32:
        return struct.pack("<i", int(value))
    if param_type == mavlink.MAV_PARAM_TYPE_UINT32:
        return struct.pack("<I", int(value))
    if param_type in (mavlink.MAV_PARAM_TYPE_INT8, mavlink.MAV_PARAM_TYPE_INT16):
        return struct.pack("<i", int(value))
    if param_type in (mavlink.MAV_PARAM_TYPE_UINT8, mavlink.MAV_PARAM_TYPE_UINT16):
        return struct.pack("<I", int(value))
    return struct.pack("<f", value)


def decode_param_value(raw4: bytes, param_type: int) -> float:
    if param_type in (MAV_PARAM_TYPE_INT32, mavlink.MAV_PARAM_TYPE_INT8, mavlink.MAV_PARAM_TYPE_INT16):
        return float(struct.unpack("<i", raw4)[0])
    if param_type in (mavlink.MAV_PARAM_TYPE_UINT32, mavlink.MAV_PARAM_TYPE_UINT8, mavlink.MAV_PARAM_TYPE_UINT16):
        return float(struct.unpack("<I", raw4)[0])
    return float(struct.unpack("<f", raw4)[0])


def param_value_raw(msg: mavlink.MAVLink_message) -> bytes:
    """The raw 4 bytes of PARAM_VALUE.param_value (first payload field)."""
    return payload_of(msg).ljust(4, b"\x00")[:4]


def pack_param_set(mav: MAVLink, target_system: int, target_component: int, name: str, raw4: bytes,
                   param_type: int) -> bytes:
    msg = mavlink.MAVLink_param_set_message(target_system, target_component, param_id_bytes(name), 0.0, param_type)
    payload = _PARAM_SET.pack(raw4, target_system, target_component, param_id_bytes(name), param_type)
    return msg._pack(mav, _PARAM_SET_CRC_EXTRA, payload)


def is_integer_param_type(param_type: int) -> bool:
    return param_type in (1, 2, 3, 4, 5, 6)  # UINT8 .. INT32


# --- more of the vocabulary (used by the sim's emulated PX4) --------------------------------

MSG_AUTOPILOT_VERSION = mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
MAV_TYPE_QUADROTOR = mavlink.MAV_TYPE_QUADROTOR
MAV_STATE_STANDBY = mavlink.MAV_STATE_STANDBY
MAV_FRAME_BODY_NED = mavlink.MAV_FRAME_BODY_NED
MAV_CMD_NAV_RETURN_TO_LAUNCH = mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH  # 20
MAV_CMD_NAV_TAKEOFF = mavlink.MAV_CMD_NAV_TAKEOFF  # 22
MAV_CMD_GET_MESSAGE_INTERVAL = mavlink.MAV_CMD_GET_MESSAGE_INTERVAL  # 510
MAV_CMD_REQUEST_MESSAGE = mavlink.MAV_CMD_REQUEST_MESSAGE  # 512
MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES = mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES  # 520

MAV_SEVERITY_EMERGENCY = mavlink.MAV_SEVERITY_EMERGENCY  # 0
MAV_SEVERITY_ALERT = mavlink.MAV_SEVERITY_ALERT
MAV_SEVERITY_CRITICAL = mavlink.MAV_SEVERITY_CRITICAL
MAV_SEVERITY_ERROR = mavlink.MAV_SEVERITY_ERROR
MAV_SEVERITY_WARNING = mavlink.MAV_SEVERITY_WARNING
MAV_SEVERITY_NOTICE = mavlink.MAV_SEVERITY_NOTICE
MAV_SEVERITY_INFO = mavlink.MAV_SEVERITY_INFO
MAV_SEVERITY_DEBUG = mavlink.MAV_SEVERITY_DEBUG  # 7

# the contract's enum (schemas.enums), equal to common.xml's (checked by a test)
MAV_LANDED_STATE_UNDEFINED = LandedState.UNDEFINED
MAV_LANDED_STATE_ON_GROUND = LandedState.ON_GROUND
MAV_LANDED_STATE_IN_AIR = LandedState.IN_AIR
MAV_LANDED_STATE_TAKEOFF = LandedState.TAKEOFF
MAV_LANDED_STATE_LANDING = LandedState.LANDING

# HEARTBEAT.base_mode bits: services/px4/modes.py (pymavlink-free, for the controller) is their one table
MAV_MODE_FLAG_AUTO_ENABLED = _modes.MAV_MODE_FLAG_AUTO_ENABLED
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = _modes.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
MAV_MODE_FLAG_GUIDED_ENABLED = _modes.MAV_MODE_FLAG_GUIDED_ENABLED
MAV_MODE_FLAG_MANUAL_INPUT_ENABLED = _modes.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
MAV_MODE_FLAG_SAFETY_ARMED = _modes.MAV_MODE_FLAG_SAFETY_ARMED
MAV_MODE_FLAG_STABILIZE_ENABLED = _modes.MAV_MODE_FLAG_STABILIZE_ENABLED

# HIGHRES_IMU.fields_updated: xacc..zgyro (bits 0-5)
HIGHRES_ACC_GYRO = 0x3F

# SET_POSITION_TARGET_*: the acceleration bits together
POS_IGNORE_ACC = POS_IGNORE_AX | POS_IGNORE_AY | POS_IGNORE_AZ

_PARAM_VALUE = struct.Struct("<4sHH16sB")
_PARAM_VALUE_CRC_EXTRA = mavlink.MAVLink_param_value_message.crc_extra


def pack_param_value(mav: MAVLink, name: str, raw4: bytes, param_type: int, param_count: int,
                     param_index: int) -> bytes:
    """One PARAM_VALUE frame carrying the 4 raw value bytes unchanged (byte-wise encoding)."""
    msg = mavlink.MAVLink_param_value_message(param_id_bytes(name), 0.0, param_type, param_count, param_index)
    payload = _PARAM_VALUE.pack(raw4, param_count & 0xFFFF, param_index & 0xFFFF, param_id_bytes(name), param_type)
    return msg._pack(mav, _PARAM_VALUE_CRC_EXTRA, payload)


# --- MAVLink 2 message signing ----------------------------------------------------------------

SIGNING_EPOCH_S = 1420070400  # 1 Jan 2015 GMT: the signing timestamp counts 10 µs units from it


class SigningKeyError(ValueError):
    """A signing key file that cannot be used, with why."""


def load_signing_key(path: str | os.PathLike) -> bytes:
    """The 32-byte secret from ``path``: 64 hex digits, or a passphrase hashed with SHA-256 (as
    MAVProxy's ``signing setup`` and QGroundControl derive it)."""
    import hashlib

    try:
        with open(path, encoding="utf-8") as f:
            text = f.read().strip()
    except OSError as exc:
        raise SigningKeyError(f"signing key {path}: {exc.strerror or exc}") from None
    if not text:
        raise SigningKeyError(f"signing key {path} is empty")
    if len(text) == 64:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass
    return hashlib.sha256(text.encode()).digest()


def setup_signing(m: MAVLink, key: bytes, link_id: int = 0, now_s: float | None = None) -> None:
    """Sign what ``m`` packs and accept only correctly signed messages in what it parses (an
    unsigned or badly signed one is a parse error: ``m.signing.reject_count`` / ``badsig_count``)."""
    import time

    if len(key) != 32:
        raise SigningKeyError(f"a MAVLink signing key has 32 bytes, not {len(key)}")
    m.signing.secret_key = key
    m.signing.sign_outgoing = True
    m.signing.link_id = link_id & 0xFF
    m.signing.timestamp = int(((time.time() if now_s is None else now_s) - SIGNING_EPOCH_S) * 100_000)
    m.signing.allow_unsigned_callback = None
