"""Ground contact during the controller's own landing (services/controller/touchdown.py)."""

from __future__ import annotations

from services.controller.touchdown import TouchdownDetector


def _detector() -> TouchdownDetector:
    return TouchdownDetector(slow_height_m=1.5, still_vz_m_s=0.12, still_s=0.3, contact_thrust_margin=0.05,
                             touchdown_vz_m_s=0.5)


def test_standing_still_low_with_thrust_below_hover_for_still_s_is_a_touchdown():
    d = _detector()
    t = 0.0
    for _ in range(100):  # descending at 0.4 m/s
        assert d.update(t, 0.4, 1.0, 0.40, 0.45, px4_on_ground=False) is None
        t += 0.004
    verdicts = []
    for _ in range(100):  # the ground: still, thrust 0.35 < hover 0.45 - 0.05
        verdicts.append(d.update(t, 0.0, 0.02, 0.35, 0.45, px4_on_ground=False))
        t += 0.004
    first = next(i for i, v in enumerate(verdicts) if v is not None)
    assert 0.3 <= first * 0.004 <= 0.3 + 0.008
    assert verdicts[first].vz_ned_m_s == 0.4 and "no vertical motion" in verdicts[first].how


def test_still_in_free_air_is_no_touchdown():
    d = _detector()
    for i in range(200):  # hovering still at hover thrust, or still but high up
        assert d.update(i * 0.004, 0.0, 0.5, 0.45, 0.45, px4_on_ground=False) is None
        assert d.update(i * 0.004, 0.0, 3.0, 0.30, 0.45, px4_on_ground=False) is None


def test_px4s_land_detector_counts_once_the_vehicle_is_slow():
    d = _detector()
    assert d.update(0.0, 0.8, 0.2, 0.40, 0.45, px4_on_ground=True) is None  # still moving fast
    td = d.update(0.004, 0.1, 0.1, 0.40, 0.45, px4_on_ground=True)
    assert td is not None and td.how == "PX4 reports landed" and td.vz_ned_m_s == 0.8


def test_reset_starts_the_stillness_over():
    d = _detector()
    for i in range(50):
        d.update(i * 0.004, 0.0, 0.02, 0.35, 0.45, px4_on_ground=False)  # 0.2 s still
    d.reset()
    assert d.update(0.2, 0.0, 0.02, 0.35, 0.45, px4_on_ground=False) is None
    assert d.update(0.45, 0.0, 0.02, 0.35, 0.45, px4_on_ground=False) is None  # 0.25 s since the reset
    assert d.update(0.51, 0.0, 0.02, 0.35, 0.45, px4_on_ground=False) is not None
