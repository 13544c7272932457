"""What a ground station may send to the vehicle through the bridge (``--gcs-forward``).

The raw MAVLink stream is forwarded both ways so QGroundControl sees the vehicle; from the ground
station everything passes except setpoints: the vehicle's setpoints come only through the gate
(one source, fresh, in range), never from a second path around it. Pure: bytes in, the messages
to forward out, counted.
"""

from __future__ import annotations

from services.px4 import mavlink as mav

BLOCKED = frozenset({mav.MSG_SET_ATTITUDE_TARGET, mav.MSG_SET_POSITION_TARGET_LOCAL_NED,
                     mav.MSG_SET_POSITION_TARGET_GLOBAL_INT})


class GcsFilter:
    def __init__(self, source_system: int, source_component: int) -> None:
        self._parser = mav.MAVLink(None, source_system, source_component)
        self._parser.robust_parsing = True
        self.parse_errors = 0
        self.setpoints_dropped = 0

    def from_gcs(self, data: bytes) -> list[bytes]:
        """One datagram from the ground station: the messages in it to forward to the vehicle."""
        parser = self._parser
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:  # pymavlink raises several types on junk; the stream starts afresh
            self.parse_errors += 1
            parser.buf, parser.buf_index = bytearray(), 0
            return []
        out = []
        for m in msgs:
            mid = m._header.msgId if hasattr(m, "_header") else -1
            if mid == mav.mavlink.MAVLINK_MSG_ID_BAD_DATA:
                self.parse_errors += 1
            elif mid in BLOCKED:
                self.setpoints_dropped += 1
            else:
                out.append(bytes(m.get_msgbuf()))
        return out
