"""What the core reports from power-on (the realistic timeline), and its ground-station services."""

from __future__ import annotations

import struct

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from tests.mock_vehicle.harness import NAN, UNIX_OFFSET_S, Harness

ARM, SET_MODE, INTERVAL = mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
PREARM, GEOFENCE = mavlink.MAV_SYS_STATUS_PREARM_CHECK, mavlink.MAV_SYS_STATUS_GEOFENCE


def until(h: Harness, t_s: float, dt: float = 0.05) -> None:
    h.run(t_s - h.t, dt=dt)


def test_arducopter_from_a_cold_boot_as_measured_on_4_5_5():
    h = Harness(ready=False, params={"MOCK_BOOT_SCALE": 1.0})
    until(h, 0.9)
    assert h.out == [] and h.command(INTERVAL, 33, 200_000) is None  # not answering yet
    until(h, 1.2)
    assert [m.get_type() for _, m in h.out] == ["HEARTBEAT"]
    for msg_id in (1, 24, 33, 32, 193, 2):
        assert h.command(INTERVAL, msg_id, 500_000) == mavlink.MAV_RESULT_ACCEPTED
    until(h, 1.45)
    assert h.messages("GLOBAL_POSITION_INT") == []
    until(h, 2.0)
    gpi = h.messages("GLOBAL_POSITION_INT")[-1]
    assert (gpi.lat, gpi.lon) == (0, 0) and abs(gpi.alt) < 100  # a message without a position
    assert h.messages("LOCAL_POSITION_NED") == []  # no EKF origin
    until(h, 8.5)
    assert h.messages("GPS_RAW_INT")[-1].fix_type == 0 and h.messages("SYSTEM_TIME")[-1].time_unix_usec == 0
    assert h.messages("EKF_STATUS_REPORT")[-1].flags == 0x00A7
    assert h.command(SET_MODE, 1, 4) == 0  # GUIDED while disarmed: accepted, arming will say why not
    until(h, 9.6)
    gps = h.messages("GPS_RAW_INT")[-1]
    assert gps.fix_type == 3 and gps.satellites_visible >= 6 and gps.eph < 200
    unix = h.messages("SYSTEM_TIME")[-1].time_unix_usec / 1e6
    assert unix == pytest.approx(UNIX_OFFSET_S + h.t, abs=0.6)  # from the injected clock, once GPS time is known
    h.clear()
    assert h.command(ARM, 1) == mavlink.MAV_RESULT_FAILED
    assert h.texts() == ["Arm: Gyros inconsistent", "Arm: AHRS: waiting for home", "Arm: Need Position Estimate"]
    until(h, 19.5)
    assert "EKF3 IMU0 origin set" in h.texts() and h.messages("LOCAL_POSITION_NED")
    assert h.messages("GLOBAL_POSITION_INT")[-1].lat != 0
    status = h.messages("SYS_STATUS")[-1]
    assert status.onboard_control_sensors_enabled & PREARM and not status.onboard_control_sensors_health & PREARM
    h.clear()
    until(h, 30.5)
    assert "PreArm: Need Position Estimate" in h.texts()  # AP_Arming reports every 30 s
    assert h.command(ARM, 1) == mavlink.MAV_RESULT_FAILED and h.texts()[-1] == "Arm: Need Position Estimate"
    h.clear()
    until(h, 40.6)
    assert "EKF3 IMU0 is using GPS" in h.texts() and h.messages("EKF_STATUS_REPORT")[-1].flags == 0x033F
    assert h.messages("SYS_STATUS")[-1].onboard_control_sensors_health & PREARM
    assert h.command(ARM, 1) == mavlink.MAV_RESULT_ACCEPTED


def test_prearm_bit_follows_the_mode_as_arducopter_does():
    h = Harness(ready=False, params={"MOCK_BOOT_SCALE": 1.0})
    h.run(23.0, dt=0.05)
    h.stream({1: 2.0})
    h.run(0.6, dt=0.05)
    assert h.messages("SYS_STATUS")[-1].onboard_control_sensors_health & PREARM  # STABILIZE needs no position
    h.command(SET_MODE, 1, 4)
    h.run(1.6, dt=0.05)
    assert not h.messages("SYS_STATUS")[-1].onboard_control_sensors_health & PREARM  # GUIDED does


@pytest.mark.parametrize("params, present, enabled, healthy", [
    ({}, True, False, True),  # FENCE_TYPE 7, not enabled: present (MAVProxy says "fence present"), healthy
    ({"FENCE_ENABLE": 1}, True, True, True),
    ({"FENCE_ENABLE": 1, "FENCE_ACTION": 0}, True, False, True),  # report only
    ({"FENCE_TYPE": 0}, False, False, True),
])
def test_sys_status_geofence_bits_as_ac_fence(params, present, enabled, healthy):
    h = Harness(params=params)
    h.stream({1: 5.0})
    h.run(0.5)
    s = h.messages("SYS_STATUS")[-1]
    got = (bool(s.onboard_control_sensors_present & GEOFENCE), bool(s.onboard_control_sensors_enabled & GEOFENCE),
           bool(s.onboard_control_sensors_health & GEOFENCE))
    assert got == (present, enabled, healthy)


def test_geofence_health_drops_in_a_breach():
    h = Harness(params={"FENCE_ENABLE": 1, "FENCE_ALT_MAX": 10, "FENCE_ACTION": 2})
    h.stream({1: 5.0})
    h.command(SET_MODE, 1, 4)
    h.command(ARM, 1)
    h.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 12)
    assert h.run_until(lambda: h.ap.fence_monitor.breached, 20)
    h.run(0.3)
    assert not h.messages("SYS_STATUS")[-1].onboard_control_sensors_health & GEOFENCE


def test_px4_from_a_cold_boot_streams_by_default_and_denies_arming_until_ekf2_fuses_gps():
    h = Harness(flavour="px4", ready=False, params={"MOCK_BOOT_SCALE": 1.0}, links=(0, 1))
    until(h, 3.0)
    types = {m.get_type() for _, m in h.out}
    assert {"HEARTBEAT", "SYS_STATUS", "ATTITUDE", "GPS_RAW_INT", "ESTIMATOR_STATUS", "EXTENDED_SYS_STATE"} <= types
    assert "GLOBAL_POSITION_INT" not in types  # no global position yet
    assert h.messages("ESTIMATOR_STATUS")[-1].flags == 0xA5
    assert {lid for lid, m in h.out if m.get_type() == "ATTITUDE"} == {0, 1}  # on every link
    h.clear()
    assert h.command(ARM, 1) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert h.texts() == ["Preflight Fail: No valid global position estimate",
                         "Arming denied: Resolve system health failures firs", "t"]  # chunked STATUSTEXT
    assert h.messages("STATUSTEXT")[-1].id == h.messages("STATUSTEXT")[-2].id != 0
    until(h, 15.1)  # ESTIMATOR_STATUS comes at 0.5 Hz
    assert h.messages("GLOBAL_POSITION_INT") and h.messages("ESTIMATOR_STATUS")[-1].flags == 0x033F
    assert h.command(SET_MODE, 129, 6, 0) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED  # OFFBOARD: no setpoints
    assert h.command(ARM, 1) == mavlink.MAV_RESULT_ACCEPTED


def test_px4_stream_rates_are_per_link():
    h = Harness(flavour="px4", links=(0, 1))
    assert h.command(INTERVAL, 33, 1e6 / 20, link_id=1) == mavlink.MAV_RESULT_ACCEPTED
    h.clear()
    h.run(2.0)
    per_link = [sum(1 for lid, m in h.out if lid == k and m.get_type() == "GLOBAL_POSITION_INT") for k in (0, 1)]
    assert 9 <= per_link[0] <= 11 and 39 <= per_link[1] <= 41  # the default 5 Hz stays on link 0


def test_mission_protocol_download_upload_and_clear():
    h = Harness()
    count = h.send(mavlink.MAVLink_mission_request_list_message(1, 1, 0))[0]
    assert count.get_type() == "MISSION_COUNT" and count.count == 1  # ArduPilot: home is item 0
    home = h.send(mavlink.MAVLink_mission_request_int_message(1, 1, 0, 0))[0]
    assert home.get_type() == "MISSION_ITEM_INT" and home.seq == 0 and home.x != 0
    assert h.send(mavlink.MAVLink_mission_request_list_message(1, 1, 1))[0].count == 0  # fence
    request = h.send(mavlink.MAVLink_mission_count_message(1, 1, 3, 2))[0]  # three rally points
    for seq in range(3):
        assert request.get_type() == "MISSION_REQUEST_INT" and request.seq == seq
        item = mavlink.MAVLink_mission_item_int_message(1, 1, seq, 6, 5100, 0, 1, 0, 0, 0, 0, -353600000 + seq, 1491600000, 20, 2)
        request = h.send(item)[0]
    assert request.get_type() == "MISSION_ACK" and request.type == mavlink.MAV_MISSION_ACCEPTED and request.mission_type == 2
    assert h.send(mavlink.MAVLink_mission_request_list_message(1, 1, 2))[0].count == 3
    assert h.send(mavlink.MAVLink_mission_request_int_message(1, 1, 7, 2))[0].type == mavlink.MAV_MISSION_INVALID_SEQUENCE
    ack = h.send(mavlink.MAVLink_mission_clear_all_message(1, 1, 2))[0]
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and h.send(mavlink.MAVLink_mission_request_list_message(1, 1, 2))[0].count == 0
    assert Harness(flavour="px4").send(mavlink.MAVLink_mission_request_list_message(1, 1, 0))[0].count == 0


def test_ftp_is_answered_with_a_nak_at_once():
    h = Harness()
    name = b"@PARAM/param.pck?withdefaults=1"
    payload = struct.pack("<HBBBBBBI", 7, 3, 4, len(name), 0, 0, 0, 0) + name
    reply = h.send(mavlink.MAVLink_file_transfer_protocol_message(0, 1, 1, list(payload.ljust(251, b"\0"))))[0]
    seq, session, opcode, size, req_opcode = struct.unpack_from("<HBBBB", bytes(reply.payload))
    assert (seq, session, opcode, size, req_opcode, reply.payload[12]) == (8, 3, 129, 1, 4, 10)  # NAK FileNotFound
    assert (reply.target_system, reply.target_component) == (255, 190)


def test_reboot_command_while_disarmed_only():
    h = Harness()
    h.command(SET_MODE, 1, 4)
    h.command(ARM, 1)
    assert h.command(mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1) == mavlink.MAV_RESULT_FAILED
    h.command(ARM, 0)
    assert h.command(mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1) == mavlink.MAV_RESULT_ACCEPTED
    h.run(1.0)
    assert h.command(ARM, 1) is None and h.ap.mode_name == "GUIDED"  # silent (the boot resets the mode)
    h.run(3.0)
    assert h.ap.mode_name == "STABILIZE" and "boot" in [e.event for e in h.ap.events]


def test_setup_signing_is_stored_and_all_zero_turns_it_off():
    h = Harness()
    h.send(mavlink.MAVLink_setup_signing_message(1, 1, list(range(32)), 12345))
    assert h.ap.signing_key == bytes(range(32)) and h.ap.signing_timestamp == 12345 and h.ap.signing_changed
    h.send(mavlink.MAVLink_setup_signing_message(1, 1, [0] * 32, 0))
    assert h.ap.signing_key is None


def test_nan_command_params_from_mavsdk_are_understood():
    h = Harness(flavour="px4")
    assert h.command(ARM, 1, NAN, NAN, NAN, NAN, NAN, NAN) == mavlink.MAV_RESULT_ACCEPTED
