"""Sans-IO core, ArduPilot Copter flavour, on a fake clock: arming, take-off, the flight modes
(LAND, RTL, BRAKE, LOITER), disarming, and the failsafes that switch modes (battery, fence, GCS)."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from tests.mock_vehicle.ardupilot_codes import (ACCEPTED, ALT_HOLD, ARM, BRAKE, FAILED, GUIDED, LAND, LOITER,
                                                SET_MODE, STABILIZE, TAKEOFF)
from tests.mock_vehicle.harness import NAN, Harness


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
