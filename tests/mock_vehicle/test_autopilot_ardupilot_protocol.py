"""Sans-IO core, ArduPilot Copter flavour, on a fake clock: the MAVLink protocol around flying (command
handling and acks, parameters, message streams and intervals, what the position reports say)."""

from __future__ import annotations

import pymap3d
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from tests.mock_vehicle.ardupilot_codes import ACCEPTED, ARM, FAILED, GUIDED, LOITER, SET_MODE, TAKEOFF
from tests.mock_vehicle.harness import NAN, ORIGIN, Harness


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
