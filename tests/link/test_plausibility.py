"""The own-position plausibility filter both backends run every GLOBAL_POSITION_INT through (pure)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shiner_uav.link.plausibility import PositionFilter

LAT0, LON0 = 40.1164, -88.2434
M_PER_DEG = math.pi / 180.0 * 6_378_137.0


def _latlon(north_m: float, east_m: float) -> tuple[float, float]:
    return LAT0 + north_m / M_PER_DEG, LON0 + east_m / (M_PER_DEG * math.cos(math.radians(LAT0)))


def _offer(f: PositionFilter, north_m: float, east_m: float, vn: float, ve: float, t: float) -> bool:
    return f.offer(*_latlon(north_m, east_m), vn, ve, t)


def test_a_swarming_flight_with_gps_noise_and_hard_accelerations_is_never_judged_a_jump():
    f = PositionFilter()
    rng = np.random.default_rng(7)
    pos, vel, t = np.zeros(2), np.zeros(2), 0.0
    for k in range(3000):  # 5 min at 10 Hz: a new velocity every second, up to 6 m/s, accel 4 m/s^2
        if k % 10 == 0:
            target = rng.uniform(-6.0, 6.0, 2)
        step = np.clip(target - vel, -0.4, 0.4)
        vel = vel + step
        pos = pos + vel * 0.1
        t += 0.1 + rng.uniform(-0.04, 0.04)  # receive jitter
        noise = rng.normal(0.0, 0.7, 2)
        assert _offer(f, *(pos + noise), *vel, t), k
    assert f.rejected == 0 and f.since_s is None


def test_a_50_m_jump_is_not_used_until_the_reports_come_back():
    f = PositionFilter()
    for k in range(20):
        assert _offer(f, 0.1 * k, 0.0, 1.0, 0.0, 0.1 * k)
    assert not _offer(f, 52.0, 0.0, 0.0, 0.0, 2.0)  # 50 m in 0.1 s
    assert f.since_s == 2.0 and f.jump_m == pytest.approx(50.0, abs=0.5)
    for k in range(1, 60):  # the glitch lasts 6 s, the vehicle holds
        assert not _offer(f, 52.0, 0.0, 0.0, 0.0, 2.0 + 0.1 * k)
    assert f.rejected == 60
    assert _offer(f, 2.0, 0.3, 0.0, 0.0, 8.1)  # back where it was held
    assert f.since_s is None and f.jump_m is None


def test_a_held_vehicle_drifting_in_the_wind_is_taken_back_where_its_velocity_says():
    f = PositionFilter()
    assert _offer(f, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert not _offer(f, 40.0, 0.0, 0.0, 0.8, 0.1)
    t, east = 0.1, 0.0
    for _ in range(100):  # 10 s at 0.8 m/s east, reported honestly
        t += 0.1
        east += 0.08
        assert not _offer(f, 40.0, east, 0.0, 0.8, t)
    assert _offer(f, 0.0, east, 0.0, 0.8, t + 0.1)  # 8 m from the last plausible report, as flown


def test_a_link_gap_while_braking_from_speed_is_plausible():
    f = PositionFilter()
    for k in range(10):
        assert _offer(f, 0.6 * k, 0.0, 6.0, 0.0, 0.1 * k)
    # 10 s without a report: 3 s at 6 m/s (GUID_TIMEOUT), then the brake
    assert _offer(f, 5.4 + 18.0 + 3.0, 0.0, 0.0, 0.0, 10.9)


def test_reports_consistent_with_each_other_for_reanchor_s_are_a_real_reset():
    f = PositionFilter(reanchor_s=30.0)
    assert _offer(f, 0.0, 0.0, 0.0, 0.0, 0.0)
    t = 0.0
    while t < 29.9:
        t += 0.1
        assert not _offer(f, 25.0, 0.0, 0.0, 0.0, t)
    assert _offer(f, 25.0, 0.0, 0.0, 0.0, 30.2)
    assert _offer(f, 25.1, 0.0, 0.0, 0.0, 30.3)  # from the new anchor on


def test_no_position_and_garbage_neither_anchor_nor_count():
    f = PositionFilter()
    assert f.offer(0.0, 0.0, 0.0, 0.0, 0.0)  # lat = lon = 0 before the EKF origin
    assert f.offer(float("nan"), LON0, 0.0, 0.0, 0.1)
    assert _offer(f, 300.0, 0.0, 0.0, 0.0, 0.2)  # the first real report anchors
    assert _offer(f, 300.5, 0.0, 0.0, 0.0, 0.3)
    assert f.rejected == 0


def test_a_huge_reported_speed_does_not_excuse_a_jump():
    f = PositionFilter(max_speed_mps=30.0)
    assert _offer(f, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert not _offer(f, 200.0, 0.0, 900.0, 0.0, 0.2)  # a glitching velocity too: capped at 30 m/s


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf")])
def test_bad_settings_are_refused(bad):
    with pytest.raises(ValueError, match="margin_m"):
        PositionFilter(margin_m=bad)
