"""Sans-IO core, ArduPilot Copter flavour, on a fake clock: GUIDED setpoints (velocity, position,
global, body frame), GUID_TIMEOUT, bad setpoints and the commands that move a vehicle in GUIDED."""

from __future__ import annotations

import math

import pymap3d
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from tests.mock_vehicle.ardupilot_codes import ACCEPTED, LOITER, SET_MODE
from tests.mock_vehicle.harness import NAN, ORIGIN, Harness


def test_velocity_setpoint_moves_the_vehicle():
    h = Harness()
    h.guided_takeoff()
    n0 = h.ned()[0]
    h.run(3.0, every=lambda: h.velocity(3.0, 0, 0))
    vn, ve, vd = h.ap.body.velocity_ned_mps
    assert vn == pytest.approx(3.0, abs=0.05)
    assert 6.0 < h.ned()[0] - n0 < 9.0
    assert abs(h.alt_m() - 10) < 0.3


def test_guided_velocity_times_out_after_guid_timeout():
    h = Harness(params={"GUID_TIMEOUT": 2.0})
    h.guided_takeoff()
    h.run(2.0, every=lambda: h.velocity(3.0, 0, 0))
    h.run(1.8)  # within GUID_TIMEOUT of the last setpoint: still flying at speed
    assert h.speed_mps() == pytest.approx(3.0, abs=0.05)
    h.run(0.4)
    assert "guided_timeout" in h.events()
    h.run(1.5)  # brakes at WPNAV_ACCEL
    assert h.speed_mps() < 0.05
    assert h.ap.mode_name == "GUIDED"


def test_position_targets_never_time_out():
    h = Harness()
    h.guided_takeoff()
    h.position(20.0, 0.0, -10.0)
    h.run(15.0)
    n, e, d = h.ned()
    assert n == pytest.approx(20.0, abs=0.2) and d == pytest.approx(-10.0, abs=0.2)
    assert "guided_timeout" not in h.events()


def test_body_frame_velocity_is_rotated_by_yaw():
    h = Harness()
    h.guided_takeoff()
    # yaw east via a velocity+yaw setpoint (mask 2503), then body-frame forward
    h.velocity(0, 0, 0, mask=2503)
    h.send(mavlink.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 2503, 0, 0, 0, 0, 0, 0, 0, 0, 0, math.pi / 2, 0))
    h.run(2.0, every=lambda: h.velocity(2.0, 0, 0, frame=mavlink.MAV_FRAME_BODY_NED))
    vn, ve, _ = h.ap.body.velocity_ned_mps
    assert ve == pytest.approx(2.0, abs=0.1) and abs(vn) < 0.1


def test_setpoints_ignored_outside_guided_without_ack():
    h = Harness()
    h.guided_takeoff()
    h.command(SET_MODE, 1, LOITER)
    replies = h.velocity(3.0, 0, 0)
    assert replies == []
    h.run(1.0)
    assert h.speed_mps() < 0.1
    assert h.ap.counters["ignored_setpoint"] == 1


def test_nan_and_huge_setpoints_stop_the_vehicle_and_are_counted():
    h = Harness()
    h.guided_takeoff()
    h.run(2.0, every=lambda: h.velocity(3.0, 0, 0))
    h.velocity(NAN, 0, 0)
    h.velocity(5000.0, 0, 0)
    assert h.ap.counters["bad_setpoint"] == 2
    h.run(3.0)
    assert h.speed_mps() < 0.1


def test_unsupported_frame_stops_the_vehicle():
    h = Harness()
    h.guided_takeoff()
    h.run(2.0, every=lambda: h.velocity(3.0, 0, 0))
    h.velocity(1.0, 0, 0, frame=mavlink.MAV_FRAME_GLOBAL)
    h.run(3.0)
    assert h.speed_mps() < 0.1


def test_do_change_speed_limits_ground_speed():
    h = Harness()
    h.guided_takeoff()
    assert h.command(mavlink.MAV_CMD_DO_CHANGE_SPEED, 1, 0) == mavlink.MAV_RESULT_DENIED
    assert h.command(mavlink.MAV_CMD_DO_CHANGE_SPEED, 1, 2.0) == ACCEPTED
    h.position(50.0, 0.0, -10.0)
    h.run(8.0)
    assert h.speed_mps() == pytest.approx(2.0, abs=0.05)


def test_do_reposition_flies_to_a_global_point_in_guided():
    h = Harness()
    h.guided_takeoff()
    lat, lon, alt = pymap3d.ned2geodetic(20.0, -10.0, -12.0, ORIGIN.lat_deg, ORIGIN.lon_deg, ORIGIN.alt_m)
    replies = h.send(mavlink.MAVLink_command_int_message(1, 1, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_DO_REPOSITION,
                                                         0, 0, -1, 0, 0, 0, int(lat * 1e7), int(lon * 1e7), alt))
    assert replies[0].result == ACCEPTED
    h.run(15.0)
    n, e, d = h.ned()
    assert (n, e, d) == (pytest.approx(20.0, abs=0.2), pytest.approx(-10.0, abs=0.2), pytest.approx(-12.0, abs=0.2))


def test_global_int_setpoint_relative_altitude():
    h = Harness()
    h.guided_takeoff()
    lat, lon, _ = pymap3d.ned2geodetic(15.0, 5.0, 0.0, ORIGIN.lat_deg, ORIGIN.lon_deg, ORIGIN.alt_m)
    h.send(mavlink.MAVLink_set_position_target_global_int_message(
        0, 1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 3576, int(lat * 1e7), int(lon * 1e7), 8.0, 0, 0, 0, 0, 0, 0, 0, 0))
    h.run(12.0)
    n, e, d = h.ned()
    assert (n, e, d) == (pytest.approx(15.0, abs=0.2), pytest.approx(5.0, abs=0.2), pytest.approx(-8.0, abs=0.2))
