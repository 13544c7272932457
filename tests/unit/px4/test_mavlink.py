"""The MAVLink vocabulary (services/px4/mavlink.py): the SET_ATTITUDE_TARGET thrust_body extension
pymavlink lacks, and PX4's byte-wise parameter encoding."""

from __future__ import annotations

import struct

import pytest

from services.px4 import mavlink as mav

enc = mav.MAVLink(None, 1, 1)


def test_set_attitude_target_carries_the_thrust_body_extension():
    buf = mav.pack_set_attitude_target(enc, 77, 1, 1, 32 | 7, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.6,
                                       (0.0, 0.1, -0.6))
    m = mav.MAVLink(None, 2, 2).parse_buffer(buf)[0]
    assert m.get_type() == "SET_ATTITUDE_TARGET"  # CRC fine for a plain common-dialect reader
    assert m.thrust == pytest.approx(0.6) and m.type_mask == 39
    f = mav.unpack_set_attitude_target(m)
    assert f["thrust_body"] == pytest.approx((0.0, 0.1, -0.6)) and f["target_system"] == 1
    assert f["time_boot_ms"] == 77 and f["q"] == (1.0, 0.0, 0.0, 0.0)


def test_param_set_packs_raw_bytes_and_param_value_raw_reads_them():
    raw = struct.pack("<i", -8388607)  # a bit pattern that is a signalling NaN as float32
    buf = mav.pack_param_set(enc, 1, 1, "TEST_NEG_INT", raw, mav.MAV_PARAM_TYPE_INT32)
    m = mav.MAVLink(None, 2, 2).parse_buffer(buf)[0]
    assert m.get_type() == "PARAM_SET" and mav.payload_of(m)[:4] == raw
    assert mav.decode_param_value(raw, mav.MAV_PARAM_TYPE_INT32) == -8388607.0
    pv = mav.mavlink.MAVLink_param_value_message(b"X", 0.0, 6, 1, 0)
    payload = struct.pack("<4sHH16sB", raw, 1, 0, b"X", 6)
    m = mav.MAVLink(None, 2, 2).parse_buffer(pv._pack(enc, pv.crc_extra, payload))[0]
    assert mav.param_value_raw(m) == raw
