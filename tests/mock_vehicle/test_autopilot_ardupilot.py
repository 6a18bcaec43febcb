"""Sans-IO core, ArduPilot Copter flavour, on a fake clock."""

from __future__ import annotations

import math

import pymap3d
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from tests.mock_vehicle.harness import NAN, ORIGIN, Harness

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
FAILED = mavlink.MAV_RESULT_FAILED
SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
TAKEOFF = mavlink.MAV_CMD_NAV_TAKEOFF
GUIDED, LOITER, RTL, LAND, BRAKE, STABILIZE, ALT_HOLD = 4, 5, 6, 9, 17, 0, 2


def test_heartbeat_reports_type_autopilot_mode_and_armed_bit():
    h = Harness()
    h.clear()
    h.run(2.0)
    hb = h.messages("HEARTBEAT")[-1]
    assert (hb.type, hb.autopilot, hb.custom_mode) == (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, STABILIZE)
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == mavlink.MAV_STATE_STANDBY
    assert len(h.messages("HEARTBEAT")) == 2  # 1 Hz
    h.command(SET_MODE, 1, GUIDED)
    h.command(ARM, 1)
    h.clear()
    h.run(1.0)
    hb = h.messages("HEARTBEAT")[-1]
    assert hb.custom_mode == GUIDED
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_GUIDED_ENABLED  # position controller idle on the ground
    h.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 5)
    h.clear()
    h.run(1.0)
    hb = h.messages("HEARTBEAT")[-1]
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    assert hb.system_status == mavlink.MAV_STATE_ACTIVE


def test_arming_in_guided_before_the_ekf_uses_gps_fails_with_the_reason():
    h = Harness(ready=False)
    h.run(0.25)  # sensors ready (22 s x 0.01), no EKF origin yet (19 s x 0.01 needs the fix at 0.09 s: it has one)
    assert h.command(SET_MODE, 1, GUIDED) == ACCEPTED  # any mode may be selected while disarmed
    assert h.command(ARM, 1) == FAILED
    assert "Arm: Need Position Estimate" in h.texts()
    assert h.command(ARM, 1, 2989) == FAILED  # forcing does not skip the mandatory position check
    assert not h.ap.armed
    assert h.run_until(lambda: h.ap.estimator.using_gps, 1.0)
    assert h.command(ARM, 1) == ACCEPTED


def test_arm_in_a_mode_that_cannot_arm_fails_but_force_arms():
    h = Harness()
    assert h.command(SET_MODE, 1, LAND) == ACCEPTED
    assert h.command(ARM, 1) == FAILED
    assert "Arm: LAND mode not armable" in h.texts()
    assert h.command(ARM, 1, 2989) == ACCEPTED
    assert h.ap.armed


def test_takeoff_acceptance_rules():
    h = Harness()
    assert h.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == FAILED  # disarmed
    h.command(ARM, 1)
    assert h.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == FAILED  # STABILIZE has no user takeoff
    h.command(SET_MODE, 1, GUIDED)
    assert h.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 0) == FAILED  # not above the vehicle
    assert h.command(TAKEOFF, 0, 0, 0, 0, 0, 0, NAN) == FAILED
    assert h.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == ACCEPTED
    h.run(1.0)
    assert h.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 20) == FAILED  # already flying
    assert h.run_until(lambda: abs(h.alt_m() - 10) < 0.2, 20)
    assert "takeoff" in h.events()


def test_landed_state_goes_takeoff_then_in_air():
    h = Harness()
    h.stream()
    h.command(SET_MODE, 1, GUIDED)
    h.command(ARM, 1)
    h.tick()
    assert h.ap.landed_state() == mavlink.MAV_LANDED_STATE_ON_GROUND
    h.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 10)
    h.run(1.0)
    assert h.ap.landed_state() == mavlink.MAV_LANDED_STATE_TAKEOFF
    h.run_until(lambda: h.ap.landed_state() == mavlink.MAV_LANDED_STATE_IN_AIR, 20)
    assert abs(h.alt_m() - 10) < 0.2
    state = h.messages("EXTENDED_SYS_STATE")[-1]
    assert state.landed_state in (mavlink.MAV_LANDED_STATE_TAKEOFF, mavlink.MAV_LANDED_STATE_IN_AIR)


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


def test_unknown_command_is_unsupported_and_ack_goes_to_the_sender():
    h = Harness()
    h.clear()
    assert h.command(31000, src=(7, 42)) == mavlink.MAV_RESULT_UNSUPPORTED
    ack = h.messages("COMMAND_ACK")[-1]
    assert (ack.target_system, ack.target_component) == (7, 42)
    link_id, _ = [o for o in h.out if o[1].get_type() == "COMMAND_ACK"][-1]
    assert link_id == 0


def test_command_int_and_set_mode_message_are_handled():
    h = Harness()
    replies = h.send(mavlink.MAVLink_command_int_message(1, 1, 0, SET_MODE, 0, 0, 1, GUIDED, 0, 0, 0, 0, 0))
    assert replies[0].result == ACCEPTED and h.ap.mode_name == "GUIDED"
    replies = h.send(mavlink.MAVLink_set_mode_message(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, LOITER))
    assert replies[0].command == mavlink.MAVLINK_MSG_ID_SET_MODE and replies[0].result == ACCEPTED
    assert h.ap.mode_name == "LOITER"
    assert h.command(SET_MODE, 1, 99) == FAILED


def test_messages_for_another_system_are_ignored_and_counted():
    h = Harness()
    assert h.command(ARM, 1, target=9) is None
    assert not h.ap.armed
    assert h.ap.counters["wrong_target"] == 1


def test_land_descends_touches_down_and_disarms():
    h = Harness(params={"LAND_SPEED": 200, "WPNAV_SPEED_DN": 300})
    h.guided_takeoff()
    assert h.command(mavlink.MAV_CMD_NAV_LAND) == ACCEPTED
    assert h.ap.mode_name == "LAND"
    assert h.run_until(lambda: not h.ap.armed, 30)
    assert h.alt_m() == pytest.approx(0.0, abs=0.05)
    assert h.events()[-2:] == ["land", "disarm"]


def test_rtl_climbs_returns_home_and_lands():
    h = Harness(params={"RTL_ALT": 1500, "RTL_LOIT_TIME": 1000, "LAND_SPEED": 200, "WPNAV_SPEED_DN": 300})
    h.guided_takeoff()
    h.position(30.0, 10.0, -10.0)
    h.run(12.0)
    assert h.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH) == ACCEPTED
    max_alt = 0.0
    for _ in range(3000):
        h.run(0.02)
        max_alt = max(max_alt, h.alt_m())
        if not h.ap.armed:
            break
    assert not h.ap.armed
    assert max_alt == pytest.approx(15.0, abs=0.3)
    n, e, _ = h.ned()
    assert math.hypot(n, e) < 1.0


def test_brake_stops_and_holds():
    h = Harness()
    h.guided_takeoff()
    h.run(2.0, every=lambda: h.velocity(4.0, 0, 0))
    assert h.command(SET_MODE, 1, BRAKE) == ACCEPTED
    h.run(2.5)
    assert h.speed_mps() < 0.05
    n = h.ned()[0]
    h.run(2.0)
    assert h.ned()[0] == pytest.approx(n, abs=0.1)


def test_loiter_holds_position():
    h = Harness()
    h.guided_takeoff()
    h.command(SET_MODE, 1, LOITER)
    h.run(5.0)
    assert h.speed_mps() < 0.05 and abs(h.alt_m() - 10) < 0.3


def test_auto_disarm_after_disarm_delay_on_the_ground():
    h = Harness(params={"DISARM_DELAY": 3})
    h.command(SET_MODE, 1, GUIDED)
    h.command(ARM, 1)
    h.run(2.9)
    assert h.ap.armed
    h.run(0.2)
    assert not h.ap.armed
    assert h.ap.events[-1].data["reason"] == "auto_disarm"


def test_disarm_in_flight_is_refused_unless_forced():
    h = Harness()
    h.guided_takeoff()
    assert h.command(ARM, 0) == FAILED
    assert h.command(ARM, 0, 21196) == ACCEPTED
    h.run(3.0)
    assert h.alt_m() < 0.05  # fell


def test_battery_low_and_critical_failsafes():
    h = Harness(params={"BATT_CAPACITY": 200, "BATT_LOW_MAH": 120, "BATT_CRT_MAH": 60, "BATT_FS_LOW_ACT": 2,
                        "BATT_FS_CRT_ACT": 1, "MOCK_HOVER_A": 40, "BATT_LOW_VOLT": 0})
    h.stream()
    h.guided_takeoff()
    assert h.run_until(lambda: "battery_low" in h.events(), 60)
    assert h.ap.mode_name == "RTL"
    assert any("Battery 1 is low" in t for t in h.texts())
    assert h.run_until(lambda: "battery_critical" in h.events(), 60)
    assert h.ap.mode_name == "LAND"
    h.run(1.1)
    assert h.messages("HEARTBEAT")[-1].system_status == mavlink.MAV_STATE_CRITICAL
    assert h.messages("BATTERY_STATUS")[-1].charge_state == mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL


def test_geofence_circle_breach_triggers_rtl():
    h = Harness(params={"FENCE_ENABLE": 1, "FENCE_RADIUS": 30})
    h.guided_takeoff()
    h.run(10.0, every=lambda: h.velocity(5.0, 0, 0))  # keeps streaming: only the fence can stop it
    assert "fence_breach" in h.events()
    assert h.ap.mode_name == "RTL"
    ev = [e for e in h.ap.events if e.event == "fence_breach"][0]
    assert ev.data["kind"] == "circle" and ev.data["distance_m"] > 30


def test_geofence_ceiling_breach():
    h = Harness(params={"FENCE_ENABLE": 1, "FENCE_ALT_MAX": 10, "FENCE_ACTION": 2})
    h.command(SET_MODE, 1, GUIDED)
    h.command(ARM, 1)
    h.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 12)
    assert h.run_until(lambda: "fence_breach" in h.events(), 20)
    assert h.ap.mode_name == "LAND"


def test_gcs_heartbeat_loss_failsafe_when_enabled():
    h = Harness(params={"FS_GCS_ENABLE": 5, "FS_GCS_TIMEOUT": 2.0})
    heartbeat = lambda: h.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))  # noqa: E731
    heartbeat()
    h.command(SET_MODE, 1, GUIDED)
    h.command(ARM, 1)
    h.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 10)
    h.run(8.0, every=heartbeat, every_s=0.5)
    assert h.alt_m() > 9.5
    assert h.ap.mode_name == "GUIDED"
    h.run(2.2)
    assert "gcs_heartbeat_lost" in h.events()
    assert h.ap.mode_name == "LAND"


def test_gcs_heartbeat_loss_ignored_when_disabled():
    h = Harness()
    h.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    h.guided_takeoff()
    h.run(8.0)
    assert "gcs_heartbeat_lost" not in h.events()


def test_params_list_read_set():
    h = Harness()
    values = h.send(mavlink.MAVLink_param_request_list_message(1, 1))
    names = [v.param_id for v in values]
    assert {"GUID_TIMEOUT", "WPNAV_SPEED", "FENCE_RADIUS", "BATT_LOW_VOLT", "RTL_ALT", "SYSID_THISMAV"} <= set(names)
    assert all(v.param_count == len(names) for v in values)
    assert [v.param_index for v in values] == list(range(len(names)))
    read = h.send(mavlink.MAVLink_param_request_read_message(1, 1, b"GUID_TIMEOUT", -1))
    assert read[0].param_value == pytest.approx(3.0)
    by_index = h.send(mavlink.MAVLink_param_request_read_message(1, 1, b"", names.index("RTL_ALT")))
    assert by_index[0].param_id == "RTL_ALT"
    out = h.send(mavlink.MAVLink_param_set_message(1, 1, b"GUID_TIMEOUT", 1.5, mavlink.MAV_PARAM_TYPE_REAL32))
    assert out[0].param_value == pytest.approx(1.5) and h.ap.params["GUID_TIMEOUT"] == pytest.approx(1.5)
    assert h.send(mavlink.MAVLink_param_set_message(1, 1, b"NO_SUCH", 1.0, 9)) == []
    assert h.ap.counters["unknown_param"] == 1
    sysid = h.send(mavlink.MAVLink_param_request_read_message(1, 1, b"SYSID_THISMAV", -1))[0]
    assert sysid.param_value == 1 and sysid.param_type == mavlink.MAV_PARAM_TYPE_INT16


def test_streams_give_every_message_once_asked():
    h = Harness()
    h.stream()
    h.clear()
    h.run(2.0)
    assert len(h.messages("GLOBAL_POSITION_INT")) >= 9
    assert len(h.messages("LOCAL_POSITION_NED")) >= 9
    for mtype in ("SYS_STATUS", "GPS_RAW_INT", "ATTITUDE", "VFR_HUD", "BATTERY_STATUS", "EXTENDED_SYS_STATE",
                  "HOME_POSITION", "EKF_STATUS_REPORT", "SYSTEM_TIME"):
        assert h.messages(mtype), mtype


def test_only_heartbeat_until_asked():
    h = Harness()
    assert len(h.messages("HOME_POSITION")) == 1  # sent once, unasked, when home is set (AP_AHRS::set_home)
    h.clear()
    h.run(3.0)
    assert {m.get_type() for _, m in h.out} == {"HEARTBEAT"}


def test_set_message_interval_changes_the_rate_and_disables():
    h = Harness()
    assert h.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 33, 50_000) == ACCEPTED  # 20 Hz
    h.clear()
    h.run(2.0)
    assert 39 <= len(h.messages("GLOBAL_POSITION_INT")) <= 41
    assert h.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 33, -1) == ACCEPTED
    h.clear()
    h.run(2.0)
    assert h.messages("GLOBAL_POSITION_INT") == []
    assert h.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 33, 200_000) == ACCEPTED
    assert h.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 33, 0) == ACCEPTED  # back to the default: none
    h.clear()
    h.run(2.0)
    assert h.messages("GLOBAL_POSITION_INT") == []
    assert h.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000) == FAILED


def test_request_message_sends_it_once_after_the_ack():
    h = Harness()
    replies = h.send(mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0))
    assert [r.get_type() for r in replies] == ["COMMAND_ACK", "AUTOPILOT_VERSION"]
    version = replies[1]
    assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    assert h.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 242) == ACCEPTED  # HOME_POSITION
    assert h.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 12345) == FAILED


def test_request_data_stream_position_group():
    h = Harness()
    h.send(mavlink.MAVLink_request_data_stream_message(1, 1, mavlink.MAV_DATA_STREAM_POSITION, 10, 1))
    h.run(1.0)
    assert 9 <= len(h.messages("GLOBAL_POSITION_INT")) <= 11
    assert 9 <= len(h.messages("LOCAL_POSITION_NED")) <= 11
    h.send(mavlink.MAVLink_request_data_stream_message(1, 1, mavlink.MAV_DATA_STREAM_POSITION, 10, 0))
    h.clear()
    h.run(1.0)
    assert h.messages("GLOBAL_POSITION_INT") == []


def test_global_position_is_wgs84_consistent_and_local_is_relative_to_own_home():
    h = Harness(spawn_ne_m=(100.0, -50.0))
    h.stream()
    h.run(2.5)
    gpi = h.messages("GLOBAL_POSITION_INT")[-1]
    n, e, d = pymap3d.geodetic2ned(gpi.lat / 1e7, gpi.lon / 1e7, gpi.alt / 1000, ORIGIN.lat_deg, ORIGIN.lon_deg, ORIGIN.alt_m)
    assert (n, e) == (pytest.approx(100.0, abs=0.02), pytest.approx(-50.0, abs=0.02))
    assert gpi.relative_alt == 0
    local = h.messages("LOCAL_POSITION_NED")[-1]
    assert (local.x, local.y, local.z) == (pytest.approx(0.0), pytest.approx(0.0), pytest.approx(0.0))
    home = h.messages("HOME_POSITION")[-1]
    assert home.latitude == gpi.lat and home.longitude == gpi.lon


def test_named_value_float_samples_the_field_at_the_true_position():
    h = Harness(spawn_ne_m=(3.0, 4.0), field=lambda n, e: n * 10 + e)
    h.clear()
    h.run(1.0)
    values = h.messages("NAMED_VALUE_FLOAT")
    assert 4 <= len(values) <= 6
    assert values[-1].name == "LIGHT" and values[-1].value == pytest.approx(34.0)


def test_armed_without_position_the_position_modes_are_refused():
    h = Harness(ready=False)
    assert h.run_until(lambda: h.ap.estimator.sensors_ok, 1.0)
    assert not h.ap.estimator.using_gps
    assert h.command(ARM, 1) == ACCEPTED  # STABILIZE needs no position
    assert h.command(SET_MODE, 1, GUIDED) == FAILED
    assert "Mode change to GUIDED failed: requires position" in h.texts()
    assert h.command(SET_MODE, 1, ALT_HOLD) == ACCEPTED
    assert h.command(SET_MODE, 1, 42) == FAILED and "No such mode 42" in h.texts()


def test_command_int_takeoff_needs_global_relative_alt_frame():
    h = Harness()
    h.command(SET_MODE, 1, GUIDED)
    h.command(ARM, 1)
    bad = h.send(mavlink.MAVLink_command_int_message(1, 1, mavlink.MAV_FRAME_LOCAL_NED, TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 0, 10))
    assert bad[0].result == mavlink.MAV_RESULT_DENIED
    good = h.send(mavlink.MAVLink_command_int_message(1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 0, 10))
    assert good[0].result == ACCEPTED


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


def test_get_message_interval_and_timesync():
    h = Harness()
    replies = h.send(mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, 0, 33, 0, 0, 0, 0, 0, 0))
    assert replies[0].result == ACCEPTED and replies[1].interval_us == -1  # not streamed until asked
    h.stream()
    replies = h.send(mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, 0, 33, 0, 0, 0, 0, 0, 0))
    assert replies[1].interval_us == 200_000
    sync = h.send(mavlink.MAVLink_timesync_message(0, 123456))
    assert sync[0].ts1 == 123456


def test_unhandled_messages_are_counted():
    h = Harness()
    h.send(mavlink.MAVLink_ping_message(0, 0, 0, 0))
    assert h.ap.counters["ignored_message"] == 1


def test_a_range_bound_sent_as_float32_is_accepted_as_the_bound():
    # 0.01 travels as 0.0099999998 in PARAM_SET: refusing it left a ground station unable to set the bound
    h = Harness()
    reply = h.send(mavlink.MAVLink_param_set_message(1, 1, b"MOCK_BOOT_SCALE", 0.01, mavlink.MAV_PARAM_TYPE_REAL32))
    assert h.ap.params["MOCK_BOOT_SCALE"] == 0.01 and reply[0].param_value == pytest.approx(0.01)
    assert h.ap.counters["refused_param"] == 0
    h.send(mavlink.MAVLink_param_set_message(1, 1, b"MOCK_BOOT_SCALE", 0.0099, mavlink.MAV_PARAM_TYPE_REAL32))
    assert h.ap.params["MOCK_BOOT_SCALE"] == 0.01 and h.ap.counters["refused_param"] == 1


def test_out_of_range_parameters_are_refused_with_the_old_value():
    with pytest.raises(ValueError, match="WPNAV_SPEED"):
        Harness(params={"WPNAV_SPEED": 0})
    h = Harness()
    for name, value in ((b"PILOT_SPEED_UP", -100), (b"WPNAV_SPEED_UP", 0), (b"MOCK_BATT_CELLS", 16), (b"MOCK_WIND_N", 3e38),
                        (b"WPNAV_SPEED", 100000), (b"GUID_TIMEOUT", NAN)):
        reply = h.send(mavlink.MAVLink_param_set_message(1, 1, name, value, mavlink.MAV_PARAM_TYPE_REAL32))
        assert reply[0].param_id == name.decode() and reply[0].param_value == h.ap.params[name.decode()]
    assert h.ap.counters["refused_param"] == 6
    assert (h.ap.params["PILOT_SPEED_UP"], h.ap.params["MOCK_BATT_CELLS"], h.ap.params["WPNAV_SPEED"]) == (250, 3, 500)
    h.command(SET_MODE, 1, GUIDED)
    h.command(ARM, 1)
    assert h.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 2) == ACCEPTED
    h.run(10.0)
    assert h.alt_m() == pytest.approx(2.0, abs=0.2)
