"""The bridge's receive path without sockets or Zenoh (services/px4_bridge/mavlink/inbound.py): real
MAVLink bytes in, the samples it publishes and the events it reports out."""

from __future__ import annotations

import pytest

from schemas.enums import LandedState
from services.px4 import mavlink as mav
from services.px4_bridge.mavlink.inbound import Inbound, InboundConfig

FIELDS_WITH_BARO = 0x1FFF  # every HIGHRES_IMU field updated, pressure altitude included


class _Rig:
    def __init__(self, target_system: int | None = None, baro_source: str = "auto") -> None:
        self.published: list[tuple[str, object]] = []
        self.sent: list[object] = []
        self.fed: list[object] = []
        parser = mav.MAVLink(None, 245, 190)
        parser.robust_parsing = True
        self.rx = Inbound(InboundConfig(target_system=target_system, target_component=1, our_system=245,
                                        link_timeout_s=3.0, imu_hz=250.0, imu_id=0, baro_source=baro_source),
                          parser, lambda topic, msg, name: self.published.append((topic.name, msg)),
                          self.fed.append, lambda: True, self.sent.append)
        self.px4 = mav.MAVLink(None, 1, 1)
        self.other = mav.MAVLink(None, 7, 1)
        self.t_s = 100.0

    def send(self, *msgs, enc=None) -> list:
        enc = enc or self.px4
        data = b"".join(m.pack(enc) for m in msgs)
        self.t_s += 0.004
        return self.rx.datagram(data, self.t_s, int(self.t_s * 1e9))

    def heartbeat(self, enc=None, custom_mode: int = 0, base_mode: int = 0x1D):
        enc = enc or self.px4
        return enc.heartbeat_encode(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, base_mode, custom_mode, 3)

    def imu(self, t_us: int, alt: float = 488.0):
        return self.px4.highres_imu_encode(t_us, 0.0, 0.0, -9.81, 0.0, 0.0, 0.0, 0.2, 0.0, 0.4, 955.8, 0.0, alt,
                                           25.0, FIELDS_WITH_BARO, 0)


def test_nothing_is_published_before_the_autopilots_first_heartbeat_then_it_is_pinned():
    r = _Rig()
    assert r.send(r.imu(1_000)) == [] and r.published == []
    events = r.send(r.heartbeat())
    assert [e.kind for e in events] == ["autopilot_found", "heartbeat", "link", "status"]
    assert events[2].detail == "up" and r.rx.pin.system == 1 and r.rx.link.up
    r.send(r.imu(5_000))
    assert [name for name, _ in r.published] == ["imu", "baro"]
    imu = r.published[0][1]
    assert imu.t_us == 5_000 and imu.accel_m_s2 == pytest.approx((0.0, 0.0, -9.81), abs=1e-5)
    r.send(r.heartbeat(enc=r.other), r.other.highres_imu_encode(9_000, 0, 0, -9.81, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
                                                                 FIELDS_WITH_BARO, 0), enc=r.other)
    # another system: dropped and counted (with the IMU sample from before the first heartbeat)
    assert len(r.published) == 2 and r.rx.stats["other_systems"] == 3


def test_the_baro_falls_back_to_altitude_only_while_highres_imu_carries_none():
    r = _Rig(target_system=1)
    r.send(r.heartbeat())
    r.send(r.imu(4_000))
    r.send(r.px4.altitude_encode(4_000, 488.0, 488.0, 0.0, 0.0, 0.0, 0.0))
    assert [n for n, _ in r.published].count("baro") == 1  # ALTITUDE ignored while HIGHRES_IMU has it
    r.t_s += 2.0
    r.send(r.px4.altitude_encode(8_000, 489.0, 489.0, 0.0, 0.0, 0.0, 0.0))
    assert [n for n, _ in r.published].count("baro") == 2


def test_a_repeated_altitude_is_a_stale_copy_never_forwarded():
    # PX4's ALTITUDE repeats its last barometer height for ever, stamped with the send time, once
    # the barometer stops (seen on PX4 SIH: its baro simulation died after arming, and a frozen
    # height pinned the estimate to the ground while the vehicle climbed)
    r = _Rig(target_system=1, baro_source="altitude")
    r.send(r.heartbeat())
    for t_us, alt in ((50_000, 489.80), (100_000, 489.87), (150_000, 489.87), (200_000, 489.87), (250_000, 489.91)):
        r.send(r.px4.altitude_encode(t_us, alt, alt, 0.0, 0.0, 0.0, 0.0))
    baro = [m for n, m in r.published if n == "baro"]
    assert [round(b.pressure_alt_amsl_m, 2) for b in baro] == [489.80, 489.87, 489.91]
    assert r.rx.baro.counters() == {"baro_non_finite": 0, "baro_stale_repeats": 2}


def test_acks_status_texts_and_timesync_go_where_they_belong():
    r = _Rig(target_system=1)
    r.send(r.heartbeat())
    events = r.send(r.px4.statustext_encode(mav.MAV_SEVERITY_CRITICAL, b"Arming denied: Resolve system health"))
    texts = [e for e in events if e.kind == "text"]
    assert texts and texts[0].text.text == "Arming denied: Resolve system health" and texts[0].detail == "CRITICAL"
    r.send(r.px4.command_ack_encode(400, 0, 0, 0, 245, 190))
    assert [n for n, _ in r.published].count("command_ack") == 1
    assert len(r.fed) == 3  # heartbeat, text, ack handed to the command transactions
    r.send(r.px4.timesync_encode(0, 123456))  # PX4 asks: we answer
    assert len(r.sent) == 1 and r.sent[0].ts1 == 123456


def test_the_landed_state_is_the_contracts_enum_and_a_change_asks_for_a_status():
    r = _Rig(target_system=1)
    r.send(r.heartbeat())
    events = r.send(r.px4.extended_sys_state_encode(0, 2))
    assert [e.kind for e in events] == ["status"] and r.rx.vehicle.landed_state is LandedState.IN_AIR
    assert r.send(r.px4.extended_sys_state_encode(0, 2)) == []  # no change, no status
    r.send(r.px4.extended_sys_state_encode(0, 9))  # not a MAVLink landed state
    assert r.rx.vehicle.landed_state is LandedState.UNDEFINED


def test_garbage_is_counted_never_raised():
    r = _Rig(target_system=1)
    assert r.send() == []
    assert r.rx.datagram(b"\xfd\x09garbage that is no MAVLink" * 3, 1.0, 1) == []
    assert r.rx.stats["rx_datagrams"] == 2 and r.published == []
