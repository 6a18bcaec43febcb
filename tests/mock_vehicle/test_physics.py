"""Point-mass physics: limits, lag, ground contact, wind, noise, vectorisation."""

from __future__ import annotations

import numpy as np
import pytest

from mock_vehicle.physics import Fleet, Limits


def fleet(n: int = 1, **limits: float) -> Fleet:
    f = Fleet(np.zeros((n, 3)), rate_hz=50.0, seed=1)
    for i in range(n):
        f.set_limits(i, Limits(**limits))
        f.motors_on[i] = True
    f.advance_to(0.0)
    return f


def test_velocity_tracking_has_first_order_lag_and_accel_limit():
    f = fleet(speed_xy_mps=10.0, accel_xy_mps2=2.0, tau_s=0.5)
    f.body(0).command((8.0, 0.0, -1.0))
    f.advance_to(1.0)
    assert f.vel[0, 0] == pytest.approx(2.0, abs=0.05)  # accel-limited ramp
    f.advance_to(20.0)
    assert f.vel[0, 0] == pytest.approx(8.0, abs=0.01)


def test_speed_climb_and_descent_limits():
    f = fleet(speed_xy_mps=3.0, climb_mps=1.0, descent_mps=0.5)
    f.body(0).command((30.0, 40.0, -10.0))
    f.advance_to(10.0)
    assert np.hypot(f.vel[0, 0], f.vel[0, 1]) == pytest.approx(3.0, abs=0.01)
    assert f.vel[0, 2] == pytest.approx(-1.0, abs=0.01)
    f.body(0).command((0.0, 0.0, 5.0))
    f.advance_to(13.0)
    assert f.vel[0, 2] == pytest.approx(0.5, abs=0.01)


def test_ground_contact_stops_sinking_and_sliding():
    f = fleet()
    f.body(0).command((3.0, 0.0, 2.0))
    f.advance_to(3.0)
    assert f.pos[0, 2] == 0.0 and f.pos[0, 0] == 0.0
    assert f.body(0).on_ground


def test_motors_off_falls_to_the_ground():
    f = fleet()
    f.pos[0, 2] = -20.0
    f.motors_on[0] = False
    f.advance_to(1.0)
    assert f.pos[0, 2] == pytest.approx(-20 + 0.5 * 9.80665, abs=0.2)
    f.advance_to(5.0)
    assert f.pos[0, 2] == 0.0


def test_position_target_reached_without_overshoot():
    f = fleet(speed_xy_mps=5.0, accel_xy_mps2=2.5)
    f.pos[0, 2] = -10.0
    f.body(0).command((0.0, 0.0, 0.0), (40.0, 0.0, -10.0))
    peak = 0.0
    for k in range(1, 1001):
        f.advance_to(k * 0.02)
        peak = max(peak, f.pos[0, 0])
    assert peak < 40.05 and f.pos[0, 0] == pytest.approx(40.0, abs=0.05)


def test_vehicles_integrate_independently_in_one_fleet():
    f = fleet(3)
    f.body(0).command((1.0, 0.0, 0.0))
    f.body(2).command((0.0, -2.0, 0.0))
    f.pos[:, 2] = -5.0
    f.advance_to(5.0)
    assert f.vel[0, 0] == pytest.approx(1.0, abs=0.01) and f.vel[1].tolist() == [0.0, 0.0, 0.0]
    assert f.vel[2, 1] == pytest.approx(-2.0, abs=0.01)


def test_advance_is_idempotent_and_fixed_step():
    f = fleet()
    f.body(0).command((1.0, 0.0, -1.0))
    f.advance_to(1.0)
    snapshot = f.pos.copy()
    f.advance_to(1.0)
    f.advance_to(1.005)  # less than one step
    assert np.array_equal(f.pos, snapshot)
    with pytest.raises(ValueError):
        Fleet(np.zeros((1, 3)), rate_hz=20.0)


def test_wind_and_gps_noise_are_seeded():
    def run(seed: int) -> tuple[np.ndarray, np.ndarray]:
        f = Fleet(np.array([[0.0, 0.0, -10.0]]), seed=seed)
        f.motors_on[0] = True
        b = f.body(0)
        b.set_environment((2.0, 0.0, 0.0), gust_mps=1.0, gps_noise_m=0.5)
        f.advance_to(0.0)
        f.advance_to(10.0)
        return f.pos.copy(), f.gps_error_ned.copy()

    a, b, c = run(5), run(5), run(6)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert not np.array_equal(a[1], c[1])
    assert a[0][0, 0] > 0.5  # the wind pushed it downwind (velocity hold, no position hold)
    assert 0.0 < np.abs(a[1]).max() < 3.0


def test_sans_io_core_imports_no_transport():
    import subprocess
    import sys

    code = ("import sys, mock_vehicle.autopilot, mock_vehicle.physics, mock_vehicle.faults; "
            "print([m for m in ('socket', 'asyncio', 'selectors') if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stdout.strip() == "[]", out.stderr
