"""Sans-IO core, PX4 flavour, on a fake clock."""

from __future__ import annotations

import struct

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mock_vehicle.px4 import PX4_HOLD, PX4_LAND, PX4_OFFBOARD, PX4_RTL, PX4_TAKEOFF
from tests.mock_vehicle.harness import NAN, Harness

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
TAKEOFF = mavlink.MAV_CMD_NAV_TAKEOFF


def px4(params: dict[str, float] | None = None) -> Harness:
    return Harness(flavour="px4", params=params)


def takeoff(h: Harness, alt_m: float = 10.0) -> None:
    h.send(mavlink.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", alt_m, mavlink.MAV_PARAM_TYPE_REAL32))
    assert h.command(ARM, 1) == ACCEPTED
    assert h.command(TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, NAN) == ACCEPTED
    assert h.ap.mode == PX4_TAKEOFF
    assert h.run_until(lambda: h.ap.mode == PX4_HOLD, 30)
    assert h.alt_m() == pytest.approx(alt_m, abs=0.2)


def test_heartbeat_is_px4_with_custom_mode_encoding():
    h = px4()
    hb = h.messages("HEARTBEAT")[-1]
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4 and hb.type == mavlink.MAV_TYPE_QUADROTOR
    assert hb.custom_mode == (4 << 16) | (3 << 24)  # AUTO.LOITER (Hold)
    assert PX4_OFFBOARD == 393216


def test_takeoff_with_nan_altitude_uses_mis_takeoff_alt_then_holds():
    h = px4({"MPC_TKO_SPEED": 3.0})
    takeoff(h, 10.0)
    assert "takeoff" in h.events()
    assert h.ap.landed_state() == mavlink.MAV_LANDED_STATE_IN_AIR


def test_takeoff_rejected_when_disarmed():
    h = px4()
    assert h.command(TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, NAN) == REJECTED


def test_offboard_switch_needs_a_setpoint_stream():
    h = px4({"MPC_TKO_SPEED": 3.0})
    takeoff(h)
    assert h.command(SET_MODE, 129, 6, 0) == REJECTED  # nothing streamed yet
    assert any("Offboard" in t for t in h.texts())
    h.velocity(0, 0, 0, mask=2503)
    h.run(1.5)  # the one setpoint is now older than COM_OF_LOSS_T
    assert h.command(SET_MODE, 129, 6, 0) == REJECTED
    h.run(1.0, every=lambda: h.velocity(2.0, 0, 0, mask=2503), every_s=0.1)
    assert h.ap.mode != PX4_OFFBOARD  # setpoints outside offboard are not flown
    assert h.speed_mps() < 0.05
    assert h.command(SET_MODE, 129, 6, 0) == ACCEPTED
    h.run(2.0, every=lambda: h.velocity(2.0, 0, 0, mask=2503), every_s=0.1)
    assert h.speed_mps() == pytest.approx(2.0, abs=0.05)
    assert h.messages("HEARTBEAT")[-1].custom_mode == PX4_OFFBOARD


def test_offboard_loss_after_com_of_loss_t_goes_to_hold():
    h = px4({"MPC_TKO_SPEED": 3.0, "COM_OF_LOSS_T": 0.5})
    takeoff(h)
    h.run(0.5, every=lambda: h.velocity(2.0, 0, 0), every_s=0.05)
    assert h.command(SET_MODE, 129, 6, 0) == ACCEPTED
    h.run(2.0, every=lambda: h.velocity(2.0, 0, 0), every_s=0.05)
    assert h.ap.mode == PX4_OFFBOARD
    h.run(0.45)
    assert h.ap.mode == PX4_OFFBOARD
    h.run(0.1)
    assert h.ap.mode == PX4_HOLD
    assert "offboard_loss" in h.events()
    h.run(3.0)
    assert h.speed_mps() < 0.05


@pytest.mark.parametrize("action, mode", [(3, PX4_RTL), (4, PX4_LAND), (5, PX4_HOLD)])
def test_offboard_loss_action_follows_com_obl_rc_act(action, mode):
    h = px4({"MPC_TKO_SPEED": 3.0, "COM_OBL_RC_ACT": action})
    takeoff(h)
    h.run(0.5, every=lambda: h.velocity(1.0, 0, 0), every_s=0.05)
    assert h.command(SET_MODE, 129, 6, 0) == ACCEPTED
    h.run(1.2)
    assert h.ap.mode == mode


def test_arm_in_offboard_needs_the_signal():
    h = px4()
    h.run(0.5, every=lambda: h.velocity(0, 0, 0), every_s=0.05)
    assert h.command(SET_MODE, 129, 6, 0) == ACCEPTED
    h.run(1.5)  # stream stopped; disarmed, so no failsafe but no signal
    assert h.command(ARM, 1) == REJECTED
    h.run(0.5, every=lambda: h.velocity(0, 0, -1.0), every_s=0.05)
    assert h.command(ARM, 1) == ACCEPTED


def test_offboard_climb_setpoint_takes_off_from_the_ground():
    h = px4()
    h.run(0.5, every=lambda: h.velocity(0, 0, -1.0), every_s=0.05)
    h.command(SET_MODE, 129, 6, 0)
    h.command(ARM, 1)
    h.run(3.0, every=lambda: h.velocity(0, 0, -1.0), every_s=0.05)
    assert h.alt_m() > 2.0 and not h.ap.landed


def test_manual_modes_rejected_without_rc():
    h = px4()
    assert h.command(SET_MODE, 129, 3, 0) == REJECTED  # POSCTL


def test_land_then_auto_disarm_after_com_disarm_land():
    h = px4({"MPC_TKO_SPEED": 3.0, "MPC_LAND_SPEED": 3.0, "MPC_Z_VEL_MAX_DN": 3.0})
    takeoff(h)
    assert h.command(mavlink.MAV_CMD_NAV_LAND) == ACCEPTED
    assert h.run_until(lambda: h.ap.landed, 20)
    assert h.ap.armed
    h.run(2.1)
    assert not h.ap.armed


def test_disarm_preflight_after_com_disarm_prflt():
    h = px4({"COM_DISARM_PRFLT": 2.0})
    h.command(ARM, 1)
    h.run(1.9)
    assert h.ap.armed
    h.run(0.2)
    assert not h.ap.armed


def test_rtl_returns_and_lands():
    h = px4({"MPC_TKO_SPEED": 3.0, "RTL_RETURN_ALT": 15, "RTL_DESCEND_ALT": 10, "MPC_LAND_SPEED": 3.0})
    takeoff(h)
    h.run(0.3, every=lambda: h.position(20, 0, -10), every_s=0.05)
    h.command(SET_MODE, 129, 6, 0)
    h.run(10.0, every=lambda: h.position(20, 0, -10), every_s=0.1)
    assert h.ned()[0] == pytest.approx(20, abs=0.5)
    assert h.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH) == ACCEPTED
    assert h.run_until(lambda: not h.ap.armed, 60)
    n, e, _ = h.ned()
    assert abs(n) < 1.0 and abs(e) < 1.0


def test_geofence_horizontal_breach_holds_by_default():
    h = px4({"MPC_TKO_SPEED": 3.0, "GF_MAX_HOR_DIST": 10})
    takeoff(h)
    h.run(0.3, every=lambda: h.velocity(3, 0, 0), every_s=0.05)
    h.command(SET_MODE, 129, 6, 0)
    h.run(6.0, every=lambda: h.velocity(3, 0, 0), every_s=0.05)
    assert "fence_breach" in h.events()
    assert h.ap.mode == PX4_HOLD


def test_battery_critical_lands_with_com_low_bat_act_2():
    h = px4({"MPC_TKO_SPEED": 3.0, "BAT1_CAPACITY": 100, "COM_LOW_BAT_ACT": 2, "MOCK_HOVER_A": 40})
    takeoff(h)
    assert h.run_until(lambda: "battery_low" in h.events(), 30)
    assert h.ap.mode == PX4_HOLD
    assert h.run_until(lambda: h.ap.mode == PX4_LAND, 30)
    assert "battery_critical" in h.events()


def test_int_params_are_encoded_bytewise():
    h = px4()
    read = h.send(mavlink.MAVLink_param_request_read_message(1, 1, b"COM_OBL_RC_ACT", -1))[0]
    assert read.param_type == mavlink.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", read.param_value))[0] == 0
    wire = struct.unpack("<f", struct.pack("<i", 4))[0]
    h.send(mavlink.MAVLink_param_set_message(1, 1, b"COM_OBL_RC_ACT", wire, mavlink.MAV_PARAM_TYPE_INT32))
    assert h.ap.params["COM_OBL_RC_ACT"] == 4
    version = h.send(mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0))[1]
    assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE


def test_request_data_stream_is_ignored_by_px4():
    h = px4()
    h.send(mavlink.MAVLink_request_data_stream_message(1, 1, mavlink.MAV_DATA_STREAM_ALL, 0, 0))
    h.clear()
    h.run(1.0)
    assert 4 <= len(h.messages("GLOBAL_POSITION_INT")) <= 6  # the default 5 Hz stream goes on
    assert h.ap.counters["ignored_message"] == 1
