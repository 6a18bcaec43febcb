"""PX4 1.14 multicopter policy: modes, arming, take-off, offboard, failsafes, reporting.

Sources (PX4/PX4-Autopilot): src/modules/commander/px4_custom_mode.h (custom_mode =
main << 16 | sub << 24), Commander.cpp (arming denied -> TEMPORARILY_REJECTED with
"Arming denied: Resolve system health failures first"; force arm/disarm with 21196),
HealthAndArmingChecks/checks/modeCheck.cpp ("No valid attitude estimate", "No valid
global position estimate", "No offboard signal", "Mode not suitable for arming",
reported as "Preflight Fail: ..."), offboardCheck.cpp (a setpoint within COM_OF_LOSS_T,
and a valid local position/velocity for position/velocity setpoints), commander_params
(COM_OBL_RC_ACT, COM_DISARM_*, NAV_DLL_ACT, COM_LOW_BAT_ACT), src/modules/mavlink
(default streams of a "normal" link, ESTIMATOR_STATUS, PARAM_ENCODE_BYTEWISE).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mock_vehicle import params as P
from mock_vehicle import telemetry as T
from mock_vehicle.battery import Px4Levels
from mock_vehicle.estimator import PX4_1_14
from mock_vehicle.flavour import (
    ACCEPTED, BASE_SENSORS, CONTROL_SENSORS, DENIED, IMU, SEVERITY_CRITICAL, SEVERITY_INFO, SEVERITY_WARNING,
    TEMP_REJECTED, Flavour, finite,
)
from mock_vehicle.physics import Limits
from mock_vehicle.setpoints import LOCAL_FRAMES_PX4

if TYPE_CHECKING:
    from mock_vehicle.autopilot import Autopilot
    from mock_vehicle.setpoints import Target


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4 custom_mode for a main mode and an AUTO sub mode."""
    return (main << 16) | (sub << 24)


PX4_OFFBOARD, PX4_TAKEOFF, PX4_HOLD = px4_custom_mode(6), px4_custom_mode(4, 2), px4_custom_mode(4, 3)
PX4_MISSION, PX4_RTL, PX4_LAND = px4_custom_mode(4, 4), px4_custom_mode(4, 5), px4_custom_mode(4, 6)
PX4_POSCTL, PX4_ALTCTL, PX4_MANUAL = px4_custom_mode(3), px4_custom_mode(2), px4_custom_mode(1)
PX4_ACRO, PX4_STABILIZED = px4_custom_mode(5), px4_custom_mode(7)
PX4_MODE_NAMES = {
    PX4_OFFBOARD: "OFFBOARD", PX4_TAKEOFF: "TAKEOFF", PX4_HOLD: "HOLD", PX4_MISSION: "MISSION", PX4_RTL: "RTL",
    PX4_LAND: "LAND", PX4_POSCTL: "POSCTL", PX4_ALTCTL: "ALTCTL", PX4_MANUAL: "MANUAL", PX4_ACRO: "ACRO",
    PX4_STABILIZED: "STABILIZED",
}
DISPLAY = {PX4_OFFBOARD: "Offboard", PX4_TAKEOFF: "Takeoff", PX4_HOLD: "Hold", PX4_MISSION: "Mission", PX4_RTL: "Return",
           PX4_LAND: "Land", PX4_POSCTL: "Position", PX4_ALTCTL: "Altitude", PX4_MANUAL: "Manual", PX4_ACRO: "Acro",
           PX4_STABILIZED: "Stabilized"}
PX4_BEHAVIOUR = {PX4_OFFBOARD: "offboard", PX4_TAKEOFF: "takeoff", PX4_HOLD: "hold", PX4_RTL: "rtl", PX4_LAND: "land"}
PX4_ARMABLE = {PX4_HOLD, PX4_OFFBOARD, PX4_TAKEOFF}
NEEDS_RC = {PX4_POSCTL, PX4_ALTCTL, PX4_MANUAL, PX4_ACRO, PX4_STABILIZED}
NEEDS_GLOBAL = {PX4_TAKEOFF, PX4_HOLD, PX4_MISSION, PX4_RTL}
# MAVLINK_MODE_NORMAL rates of mavlink_main.cpp for the messages emulated here, Hz
NORMAL_STREAMS_HZ = {
    T.SYS_STATUS: 1.0, T.SYSTEM_TIME: 1.0, T.GPS_RAW_INT: 1.0, T.ATTITUDE: 15.0, T.LOCAL_POSITION_NED: 1.0,
    T.GLOBAL_POSITION_INT: 5.0, T.VFR_HUD: 4.0, T.BATTERY_STATUS: 0.5, T.EXTENDED_SYS_STATE: 1.0,
    T.HOME_POSITION: 0.5, T.ESTIMATOR_STATUS: 0.5,
}


class Px4Flavour(Flavour):
    """PX4 1.14 multicopter."""

    name = "px4"
    autopilot_type = mavlink.MAV_AUTOPILOT_PX4
    timeline = PX4_1_14
    params = P.PX4
    bytewise = True
    initial_mode = PX4_HOLD
    mode_names = PX4_MODE_NAMES
    behaviours = PX4_BEHAVIOUR
    land_mode, rtl_mode, loiter_mode = PX4_LAND, PX4_RTL, PX4_HOLD
    arm_force_magic = disarm_force_magic = 21196.0
    sysid_param = "MAV_SYS_ID"
    disarm_refused_result = TEMP_REJECTED
    request_unavailable_result = mavlink.MAV_RESULT_FAILED
    estimator_msg_id = T.ESTIMATOR_STATUS

    def __init__(self) -> None:
        self._takeoff_down: float | None = None

    # -- modes --
    def decode_set_mode(self, p: list[float]) -> tuple[int | None, int]:
        if not finite(p[0], p[1], p[2]) or not int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return None, DENIED
        if not (0 <= p[1] < 256 and 0 <= p[2] < 256):
            return None, DENIED
        main = int(p[1])
        return px4_custom_mode(main, int(p[2]) if main == 4 else 0), ACCEPTED

    def _mode_failure(self, ap: Autopilot, mode: int) -> str | None:
        if mode in NEEDS_RC:
            return "No manual control input"
        if mode == PX4_MISSION:
            return "No mission available"
        if mode in NEEDS_GLOBAL and not ap.position_ok():
            return "No valid global position estimate"
        if mode == PX4_LAND and not ap.estimator.attitude_ok:
            return "No valid altitude estimate"
        if mode == PX4_OFFBOARD:
            if not ap.control.offboard_signal():
                return "No offboard signal"
            if not ap.estimator.position_known:
                return "No valid local position estimate"
        return None

    def mode_allowed(self, ap: Autopilot, mode: int) -> int:
        if mode not in PX4_MODE_NAMES:
            return DENIED
        failure = self._mode_failure(ap, mode)
        if failure is None and mode == PX4_TAKEOFF and (not ap.armed or not ap.landed):
            failure = "Takeoff denied"
        if failure is not None:
            ap.statustext(SEVERITY_CRITICAL, f"Switching to {DISPLAY[mode]} is currently not available")
            return TEMP_REJECTED
        return ACCEPTED

    def mode_entered(self, ap: Autopilot) -> None:
        if ap.behaviour == "takeoff":
            home = ap.home_ned or ap.body.position_ned_m
            target = self._takeoff_down if self._takeoff_down is not None else home[2] - ap.p("MIS_TAKEOFF_ALT")
            self._takeoff_down = None
            ap.control.start_takeoff(target, ap.p("MPC_TKO_SPEED"), home[2] - target)

    # -- arming --
    def arm_failures(self, ap: Autopilot, forced: bool) -> list[str]:
        if forced:
            return []  # 21196: arm without the preflight checks
        est = ap.estimator
        reasons = []
        if not est.attitude_ok:
            reasons.append("No valid attitude estimate")
        mode_failure = self._mode_failure(ap, ap.mode)
        if mode_failure is not None and mode_failure not in reasons:
            reasons.append(mode_failure)
        if ap.mode not in PX4_ARMABLE:
            reasons.append("Mode not suitable for arming")
        if ap.battery_levels.level in ("critical", "emergency"):
            reasons.append("Low battery")
        return reasons

    def refuse_arm(self, ap: Autopilot, reasons: list[str]) -> int:
        for reason in reasons:
            ap.statustext(SEVERITY_CRITICAL, "Preflight Fail: " + reason)
        ap.statustext(SEVERITY_CRITICAL, "Arming denied: Resolve system health failures first")
        return TEMP_REJECTED

    def disarm_refused_text(self) -> str:
        return "Disarming denied: not landed"

    def on_armed(self, ap: Autopilot, forced: bool) -> None:
        ap.statustext(SEVERITY_INFO, "Armed by external command")

    def on_disarmed(self, ap: Autopilot, reason: str) -> None:
        ap.statustext(SEVERITY_INFO, "Disarmed by " + ("external command" if reason == "command" else "auto disarm"))

    # -- take-off and setpoints --
    def takeoff(self, ap: Autopilot, p: list[float], frame: int | None, src: tuple[int, int]) -> int:
        alt_amsl = p[6]
        if not ap.armed or not ap.landed or not ap.position_ok():
            ap.statustext(SEVERITY_CRITICAL, "Takeoff denied! Please disarm and retry")
            return TEMP_REJECTED
        home = ap.home_ned or ap.body.position_ned_m
        min_down = home[2] - ap.p("MIS_TAKEOFF_ALT")
        target_down = min_down
        if finite(alt_amsl) and abs(alt_amsl) < 1e5:
            target_down = ap.origin.alt_m - alt_amsl
            if target_down > min_down:  # navigator takeoff.cpp: below home + MIS_TAKEOFF_ALT
                target_down = min_down
                ap.statustext(SEVERITY_CRITICAL, f"Using minimum takeoff altitude: {home[2] - min_down:.2f} m")
        ap.controller = src
        self._takeoff_down = target_down
        ap.enter_mode(PX4_TAKEOFF, "command")
        return ACCEPTED

    def takeoff_complete(self, ap: Autopilot) -> None:
        if ap.mode == PX4_TAKEOFF:
            ap.enter_mode(PX4_HOLD, "takeoff_complete")
            ap.control.hold_ned = ap.body.position_ned_m

    def setpoint_frames(self) -> tuple[int, ...]:
        return LOCAL_FRAMES_PX4

    def accept_target(self, ap: Autopilot, target: Target, src: tuple[int, int]) -> None:
        control = ap.control
        kind = "posvel" if target.pos is not None and target.vel is not None else ("pos" if target.pos is not None else "vel")
        vel = target.vel or (0.0, 0.0, 0.0)
        control.sp_times.append(ap.now_s)
        control.pending_sp = (kind, vel, target.pos)  # recorded in any mode, flown in OFFBOARD
        if ap.behaviour != "offboard":
            return
        climbing = (kind == "vel" and vel[2] < -0.2) or (target.pos is not None and target.pos[2] < ap.body.position_ned_m[2] - 0.5)
        if ap.landed and ap.armed and climbing:
            ap.took_off(None)  # PX4 takes off in offboard when the setpoint asks to climb
        ap.controller = src
        control.set_target(kind, vel, target.pos)

    def offboard_lost(self, ap: Autopilot) -> None:
        action = int(ap.p("COM_OBL_RC_ACT"))
        ap.statustext(SEVERITY_CRITICAL, "Failsafe activated: no offboard signal")
        ap.event("offboard_loss", action=action)
        if action == 7:
            ap.disarm(force=True, reason="offboard_loss")
            return
        # 0 Position, 1 Altitude, 2 Manual need RC, which the mock has none of: PX4 falls back to Hold
        ap.enter_mode({3: PX4_RTL, 4: PX4_LAND, 6: PX4_LAND}.get(action, PX4_HOLD), "offboard_loss")

    def reposition(self, ap: Autopilot, target: tuple[float, float, float], p: list[float], src: tuple[int, int]) -> int:
        result = ap.set_mode(PX4_HOLD, src)
        if result == ACCEPTED:
            ap.control.hold_ned = target
        return result

    # -- motion parameters --
    def limits(self, ap: Autopilot, speed_override_mps: float | None) -> Limits:
        return Limits(
            speed_xy_mps=max(0.2, speed_override_mps or ap.p("MPC_XY_VEL_MAX")), climb_mps=ap.p("MPC_Z_VEL_MAX_UP"),
            descent_mps=ap.p("MPC_Z_VEL_MAX_DN"), accel_xy_mps2=ap.p("MPC_ACC_HOR"), accel_z_mps2=ap.p("MPC_ACC_UP_MAX"),
            tau_s=ap.p("MOCK_TAU_S"))

    def land_rate_mps(self, ap: Autopilot, height_m: float) -> float:
        return ap.p("MPC_LAND_SPEED") if height_m < ap.p("MPC_LAND_ALT1") else ap.p("MPC_Z_VEL_MAX_DN")

    def rtl_alt_m(self, ap: Autopilot) -> float:
        return ap.p("RTL_RETURN_ALT")

    def rtl_descend_m(self, ap: Autopilot) -> float | None:
        return ap.p("RTL_DESCEND_ALT") if ap.p("RTL_DESCEND_ALT") > 0 else None

    def rtl_loiter_s(self, ap: Autopilot) -> float | None:
        delay = ap.p("RTL_LAND_DELAY")
        return None if delay < 0 else delay  # negative: hover at the descend altitude for ever

    # -- failsafes --
    def capacity_mah(self, ap: Autopilot) -> float:
        return ap.p("BAT1_CAPACITY") if ap.p("BAT1_CAPACITY") > 0 else 5000.0

    def new_battery_levels(self) -> Px4Levels:
        return Px4Levels()

    def battery(self, ap: Autopilot) -> None:
        level = ap.battery_levels.update(ap.battery, self.capacity_mah(ap), ap.p("BAT_LOW_THR"), ap.p("BAT_CRIT_THR"),
                                         ap.p("BAT_EMERGEN_THR"))
        if level is None:
            return
        ap.in_failsafe = True
        ap.statustext(SEVERITY_CRITICAL if level != "low" else SEVERITY_WARNING,
                      f"{'Low' if level == 'low' else level.capitalize()} battery level!")
        act = int(ap.p("COM_LOW_BAT_ACT"))
        ap.event(f"battery_{'critical' if level == 'emergency' else level}", action=act, level=level,
                 voltage_v=round(ap.battery.voltage_v, 3))
        if act in (2, 3) and level in ("critical", "emergency"):
            self.failsafe_mode(ap, PX4_RTL if act == 3 and level == "critical" else PX4_LAND, f"battery_{level}")

    def fence(self, ap: Autopilot, dist_m: float, alt_m: float) -> None:
        tr = ap.fence_monitor.check(dist_m, alt_m, ap.p("GF_MAX_HOR_DIST"), ap.p("GF_MAX_VER_DIST"))
        if tr is None:
            return
        if tr[0] == "clear":
            ap.event("fence_clear")
            return
        act = int(ap.p("GF_ACTION"))
        ap.statustext(SEVERITY_CRITICAL, "Geofence violated")
        ap.event("fence_breach", kind=tr[1], distance_m=round(dist_m, 2), alt_m=round(alt_m, 2), action=act)
        if act == 4:
            ap.disarm(force=True, reason="fence_terminate")
        elif act in (2, 3, 5) and ap.behaviour not in ("land", "rtl"):
            self.failsafe_mode(ap, {2: PX4_HOLD, 3: PX4_RTL, 5: PX4_LAND}[act], "fence_breach")

    def link_loss(self, ap: Autopilot) -> None:
        action = int(ap.p("NAV_DLL_ACT"))
        if action == 0 or ap.landed:
            return
        mon = ap.link_monitor
        tr = mon.check(ap.now_s, mon.last_heard_s([ap.controller] if ap.controller else None), ap.p("COM_DL_LOSS_T"))
        if tr is None:
            return
        if tr[0] == "regained":
            ap.in_failsafe = ap.battery_levels.level != "ok"
            ap.event("gcs_heartbeat_regained")
            return
        ap.in_failsafe = True
        ap.statustext(SEVERITY_CRITICAL, "Failsafe activated: no connection to ground station")
        ap.event("gcs_heartbeat_lost", age_s=round(tr[1], 3), action=action)
        if action in (5, 6):
            ap.disarm(force=True, reason="gcs_heartbeat_lost")
        elif action in (1, 2, 3):
            self.failsafe_mode(ap, {1: PX4_HOLD, 2: PX4_RTL, 3: PX4_LAND}[action], "gcs_heartbeat_lost")

    def ekf_check_enabled(self, ap: Autopilot) -> bool:
        return True

    def ekf_failsafe(self, ap: Autopilot, transition: str) -> None:
        """Commander failsafe: a mode that needs a position without one lands."""
        if transition == "cleared":
            ap.event("ekf_failsafe_cleared")
            return
        ap.event("ekf_failsafe", action=PX4_LAND)
        if ap.behaviour in ("hold", "rtl", "takeoff", "offboard") and not ap.landed:
            ap.in_failsafe = True
            ap.statustext(SEVERITY_CRITICAL, "Failsafe activated: no position estimate, landing")
            ap.enter_mode(PX4_LAND, "ekf_failsafe")

    def auto_disarm(self, ap: Autopilot) -> None:
        if not ap.landed:
            return
        since = ap.ground_since_s if ap.ground_since_s is not None else ap.arm_time_s
        delay = ap.p("COM_DISARM_LAND") if ap.has_taken_off else ap.p("COM_DISARM_PRFLT")
        if delay > 0 and ap.now_s - since >= delay:
            ap.disarm(reason="auto_disarm")

    # -- reporting --
    def base_mode(self, ap: Autopilot) -> int:
        flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if ap.behaviour in ("offboard", "takeoff", "hold", "rtl", "land") or ap.mode == PX4_MISSION:
            flags |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        else:
            flags |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if ap.armed:
            flags |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        return flags

    def system_status(self, ap: Autopilot) -> int:
        if ap.in_failsafe and ap.armed:
            return mavlink.MAV_STATE_CRITICAL
        return mavlink.MAV_STATE_ACTIVE if ap.armed else mavlink.MAV_STATE_STANDBY

    def sys_status_bits(self, ap: Autopilot) -> tuple[int, int, int]:
        est = ap.estimator
        present = enabled = BASE_SENSORS | CONTROL_SENSORS | mavlink.MAV_SYS_STATUS_PREARM_CHECK
        health = BASE_SENSORS | CONTROL_SENSORS
        if not est.attitude_ok:
            health &= ~(mavlink.MAV_SYS_STATUS_AHRS | IMU)
        if not est.fix:
            health &= ~mavlink.MAV_SYS_STATUS_SENSOR_GPS
        if ap.battery_levels.level != "ok":
            health &= ~mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
        if self.prearm_healthy(ap):
            health |= mavlink.MAV_SYS_STATUS_PREARM_CHECK
        if not ap.fence_monitor.breached:
            health |= mavlink.MAV_SYS_STATUS_GEOFENCE  # not present; its health bit only drops in a breach
        return present, enabled, health

    def default_streams(self) -> dict[int, float]:
        return {msg_id: 1.0 / hz for msg_id, hz in NORMAL_STREAMS_HZ.items()}

    def autopilot_version(self, ap: Autopilot) -> Any:
        caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT | mavlink.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE | mavlink.MAV_PROTOCOL_CAPABILITY_FTP
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY)
        return mavlink.MAVLink_autopilot_version_message(
            caps, (1 << 24) | (14 << 16) | (3 << 8) | 255, 0, 0, 0, [0x6d, 0x6f, 0x63, 0x6b, 0, 0, 0, 0], [0] * 8, [0] * 8,
            0x26AC, 0x0011, 0x4D4F434B0000 + ap.sysid, [0] * 18)

    def estimator_status(self, ap: Autopilot) -> Any:
        est = ap.estimator
        if not est.started:
            return None
        vel, pos_h, pos_v = est.variances()
        acc_h = 0.5 if est.using_gps else 0.0
        return mavlink.MAVLink_estimator_status_message(int(ap.t_boot_s * 1e6), est.flags(), vel, pos_h, pos_v, 0.05,
                                                        0.0, 0.0, acc_h, 0.8 if est.attitude_ok else 0.0)

    def global_position_available(self, ap: Autopilot) -> bool:
        return ap.estimator.origin_set
