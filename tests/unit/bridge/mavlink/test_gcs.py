"""The ground-station filter (mavlink/gcs.py) on real MAVLink bytes: anything passes but setpoints."""

from __future__ import annotations

from services.px4 import mavlink as mav
from services.px4_bridge.mavlink.gcs import GcsFilter


def test_the_ground_station_may_send_anything_but_setpoints():
    gcs = mav.MAVLink(None, 255, 190)
    m = mav.mavlink
    hb = m.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3).pack(gcs)
    sp = m.MAVLink_set_attitude_target_message(0, 1, 1, 0, [1, 0, 0, 0], 0, 0, 0, 0.9).pack(gcs)
    pos = m.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 0, 0, 0, -5, 0, 0, 0, 0, 0, 0, 0, 0).pack(gcs)
    f = GcsFilter(245, 190)
    out = f.from_gcs(hb + sp + pos)
    assert out == [bytes(hb)] and f.setpoints_dropped == 2 and f.parse_errors == 0
    assert f.from_gcs(b"\xfd\x09garbage") == []
