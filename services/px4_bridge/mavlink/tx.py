"""Everything the bridge sends to the autopilot goes through one :class:`Tx`: one MAVLink encoder
(our system and component ids, one sequence counter, signing when configured) and one lock, so
the receive path, the tick, the command scheduler, the setpoints and the ground-station forwarder
never interleave two messages' bytes or sequence numbers.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

from services.px4 import mavlink as mav
from services.px4_bridge import commands


class Tx:
    def __init__(self, transport, encoder, target: Callable[[], tuple[int, int]], heartbeat_type: str) -> None:
        self.transport = transport
        self._enc = encoder
        self._target = target  # (system, component) of the pinned autopilot
        self._hb_type = mav.MAV_TYPE_GCS if heartbeat_type == "gcs" else mav.MAV_TYPE_ONBOARD_CONTROLLER
        self._lock = threading.Lock()

    def packed(self, packer: Callable) -> bool:
        """Pack with our encoder (``packer(encoder) -> bytes``) and send; False if the send failed."""
        with self._lock:
            buf = packer(self._enc)
            self._enc.seq = (self._enc.seq + 1) & 0xFF
            return self.transport.send(buf)

    def msg(self, msg) -> bool:
        return self.packed(msg.pack)

    def raw(self, buf: bytes) -> bool:
        """Bytes packed elsewhere (a ground station's own message, its ids and sequence kept)."""
        with self._lock:
            return self.transport.send(buf)

    def heartbeat(self) -> bool:
        return self.msg(mav.mavlink.MAVLink_heartbeat_message(self._hb_type, mav.MAV_AUTOPILOT_INVALID, 0, 0,
                                                              mav.MAV_STATE_ACTIVE, 3))

    def command(self, s: commands.Send) -> None:
        """One message of a command transaction (the scheduler's port)."""
        ts, tc = self._target()
        m = mav.mavlink
        if s.kind == "command_long":
            self.msg(m.MAVLink_command_long_message(ts, tc, s.command, s.confirmation, *s.params))
        elif s.kind == "param_request_read":
            self.msg(m.MAVLink_param_request_read_message(ts, tc, mav.param_id_bytes(s.param_name), -1))
        elif s.kind == "param_set":
            self.packed(lambda enc: mav.pack_param_set(enc, ts, tc, s.param_name, s.param_raw, s.param_type))
        elif s.kind == "request_heartbeat":
            self.msg(m.MAVLink_command_long_message(ts, tc, mav.MAV_CMD_REQUEST_MESSAGE, 0, float(mav.MSG_HEARTBEAT),
                                                    0, 0, 0, 0, 0, 0))
