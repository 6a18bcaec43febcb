"""ArduCopter 4.5 policy: modes, arming, take-off, setpoints, failsafes, reporting.

Sources (ArduPilot/ardupilot): ArduCopter/mode.h (numbers), mode.cpp (Copter::set_mode:
any mode may be selected while disarmed, "Mode change to X failed: requires position"
when armed without a position), AP_Arming.cpp / AP_Arming_Copter.cpp (check_failed
prefixes "PreArm: " periodically every 30 s and "Arm: " during an arming attempt; forced
arming still runs the mandatory checks: AHRS ready and "Need Position Estimate" in
modes that need GPS), mode_guided.cpp, mode_land.cpp, ekf_check.cpp, AP_BattMonitor,
AC_Fence, GCS.cpp update_sensor_status_flags (SYS_STATUS bits), GCS_Common.cpp.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mock_vehicle import params as P
from mock_vehicle.battery import ArduPilotLevels
from mock_vehicle.estimator import ARDUCOPTER_4_5
from mock_vehicle.flavour import (
    ACCEPTED, BASE_SENSORS, CONTROL_SENSORS, DENIED, FAILED, IMU, SEVERITY_CRITICAL, SEVERITY_WARNING, UNSUPPORTED,
    Flavour, finite,
)
from mock_vehicle.physics import Limits
from mock_vehicle.setpoints import LOCAL_FRAMES_ARDUPILOT

if TYPE_CHECKING:
    from mock_vehicle.autopilot import Autopilot
    from mock_vehicle.setpoints import Target

AP_MODES = {
    "STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6,
    "CIRCLE": 7, "LAND": 9, "DRIFT": 11, "SPORT": 13, "FLIP": 14, "AUTOTUNE": 15, "POSHOLD": 16,
    "BRAKE": 17, "THROW": 18, "AVOID_ADSB": 19, "GUIDED_NOGPS": 20, "SMART_RTL": 21,
}
AP_MODE_NAMES = {v: k for k, v in AP_MODES.items()}
AP_BEHAVIOUR = {0: "hover", 2: "hover", 4: "guided", 5: "hold", 6: "rtl", 9: "land", 16: "hold", 17: "brake", 21: "rtl"}
AP_NEEDS_POSITION = {3, 4, 5, 6, 7, 11, 16, 17, 21}  # Mode::requires_GPS()
AP_ARMABLE = {0, 2, 4, 5, 16}  # Mode::allows_arming()
PREARM_DISPLAY_PERIOD_S = 30.0  # AP_Arming PREARM_DISPLAY_PERIOD
GCS_FAILSAFE_TARGET = {1: 6, 2: 6, 3: 6, 4: 6, 5: 9, 6: 6}
FENCE_TARGET = {1: 6, 2: 9, 3: 6, 4: 17, 5: 6}
BATTERY_TARGET = {1: 9, 2: 6, 3: 6, 4: 6, 6: 6}


class ArduPilotFlavour(Flavour):
    """ArduCopter 4.5."""

    name = "ardupilot"
    autopilot_type = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    timeline = ARDUCOPTER_4_5
    params = P.ARDUPILOT
    initial_mode = AP_MODES["STABILIZE"]
    mode_names = AP_MODE_NAMES
    behaviours = AP_BEHAVIOUR
    land_mode, rtl_mode, loiter_mode = 9, 6, 5
    arm_force_magic = 2989.0
    disarm_force_magic = 21196.0
    sysid_param = "SYSID_THISMAV"
    streams_data_groups = True
    disarm_refused_result = FAILED
    request_unavailable_result = ACCEPTED  # GCS_MAVLINK::handle_command_request_message queues it regardless
    estimator_msg_id = 193  # EKF_STATUS_REPORT

    def boot(self, ap: Autopilot) -> None:
        self._prearm_shown_s = ap.now_s
        self._prearm_ok = False

    # -- modes --
    def decode_set_mode(self, p: list[float]) -> tuple[int | None, int]:
        if not finite(p[0]) or not int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return None, UNSUPPORTED
        if not finite(p[1]) or not 0 <= p[1] < 256:
            return None, FAILED
        return int(p[1]), ACCEPTED

    def mode_allowed(self, ap: Autopilot, mode: int) -> int:
        if mode not in AP_MODE_NAMES:
            ap.statustext(SEVERITY_WARNING, f"No such mode {mode}")
            return FAILED
        name = AP_MODE_NAMES[mode]
        if mode not in AP_BEHAVIOUR:
            ap.statustext(SEVERITY_WARNING, f"Mode change to {name} failed: init failed")
            return FAILED
        if ap.armed and mode in AP_NEEDS_POSITION and not ap.position_ok():
            ap.statustext(SEVERITY_WARNING, f"Mode change to {name} failed: requires position")
            return FAILED
        return ACCEPTED

    # -- arming --
    def _needs_gps(self, ap: Autopilot) -> bool:
        fence_gps = bool(ap.p("FENCE_ENABLE")) and int(ap.p("FENCE_TYPE")) & 2
        return ap.mode in AP_NEEDS_POSITION or bool(fence_gps)

    def arm_failures(self, ap: Autopilot, forced: bool, arming: bool = True) -> list[str]:
        """Failing checks; arming=False: the pre-arm checks only (the mode check runs at arming, arm_checks)."""
        est = ap.estimator
        checks = not forced and ap.p("ARMING_CHECK") != 0
        needs_gps = self._needs_gps(ap)
        reasons = []
        if not est.started:
            reasons.append("AHRS: EKF3 not started")
        elif not est.attitude_ok:
            reasons.append("AHRS: Not healthy")
        if checks and not est.sensors_ok:
            reasons.append("Gyros inconsistent")
        if checks and needs_gps:
            if not est.fix:
                reasons.append("GPS 1: Bad fix")
            elif ap.home_ned is None:
                reasons.append("AHRS: waiting for home")
        if needs_gps and not ap.position_ok():
            reasons.append("Need Position Estimate")
        if checks and ap.battery_levels.level != "ok":
            reasons.append("Battery failsafe")
        if arming and not forced and ap.mode not in AP_ARMABLE:
            reasons.append(f"{AP_MODE_NAMES.get(ap.mode, ap.mode)} mode not armable")
        return reasons

    def refuse_arm(self, ap: Autopilot, reasons: list[str]) -> int:
        for reason in reasons:
            ap.statustext(SEVERITY_CRITICAL, "Arm: " + reason)
        return FAILED

    def periodic(self, ap: Autopilot) -> None:
        """AP_Arming::update: PreArm failures every 30 s, and at once when the checks start failing."""
        if ap.armed:
            self._prearm_ok = True
            return
        reasons = self.arm_failures(ap, forced=False, arming=False)
        ok = not reasons
        if not ok and (self._prearm_ok or ap.now_s - self._prearm_shown_s >= PREARM_DISPLAY_PERIOD_S):
            for reason in reasons:
                ap.statustext(SEVERITY_CRITICAL, "PreArm: " + reason)
            self._prearm_shown_s = ap.now_s
        self._prearm_ok = ok

    def disarm_refused_text(self) -> str:
        return "Disarm: vehicle is flying"

    def on_armed(self, ap: Autopilot, forced: bool) -> None:
        if not forced and ap.p("ARMING_CHECK") == 0:
            ap.statustext(SEVERITY_WARNING, "Warning: Arming Checks Disabled")

    # -- take-off and setpoints --
    def takeoff(self, ap: Autopilot, p: list[float], frame: int | None, src: tuple[int, int]) -> int:
        if frame is not None and frame != mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT:
            return DENIED  # handle_MAV_CMD_NAV_TAKEOFF
        alt_m, must_navigate = p[6], p[2] == 0.0
        # Mode::do_user_takeoff: armed, landed, a mode with user take-off, target above the vehicle
        if not finite(alt_m) or not ap.armed or not ap.landed or abs(alt_m) > 1e4:
            return FAILED
        if not (ap.behaviour == "guided" or ap.mode in (5, 16) or (ap.mode == 2 and not must_navigate)):
            return FAILED
        home = ap.home_ned or ap.body.position_ned_m
        target_down = home[2] - alt_m
        if target_down >= ap.body.position_ned_m[2] - 0.01:
            return FAILED
        ap.controller = src
        ap.control.start_takeoff(target_down, max(0.1, ap.p("WPNAV_SPEED_UP") / 100.0), alt_m)
        return ACCEPTED

    def setpoint_frames(self) -> tuple[int, ...]:
        return LOCAL_FRAMES_ARDUPILOT

    def setpoints_ignored(self, ap: Autopilot) -> bool:
        return ap.behaviour != "guided"  # GCS_MAVLink_Copter: only GUIDED takes targets, silently

    def accept_target(self, ap: Autopilot, target: Target, src: tuple[int, int]) -> None:
        control = ap.control
        control.sp_times.append(ap.now_s)
        if ap.landed:
            control.sp_time_s = ap.now_s
            return  # is_disarmed_or_landed(): ground handling only, no take-off from a setpoint
        ap.controller = src
        kind = "posvel" if target.pos is not None and target.vel is not None else ("pos" if target.pos is not None else "vel")
        control.set_target(kind, target.vel or (0.0, 0.0, 0.0), target.pos)

    def reject_target(self, ap: Autopilot, reason: str) -> None:
        ap.control.stop()  # invalid input or an unsupported frame stops the vehicle

    def reposition(self, ap: Autopilot, target: tuple[float, float, float], p: list[float], src: tuple[int, int]) -> int:
        if ap.mode != AP_MODES["GUIDED"]:
            if not (finite(p[1]) and int(p[1]) & 1):  # MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
                return DENIED
            if ap.set_mode(AP_MODES["GUIDED"], src) != ACCEPTED:
                return FAILED
        ap.control.set_target("pos", (0.0, 0.0, 0.0), target)
        return ACCEPTED

    # -- motion parameters --
    def limits(self, ap: Autopilot, speed_override_mps: float | None) -> Limits:
        up = ap.p("PILOT_SPEED_UP") / 100.0
        dn = ap.p("PILOT_SPEED_DN") / 100.0 or up
        return Limits(
            speed_xy_mps=speed_override_mps or ap.p("WPNAV_SPEED") / 100.0, climb_mps=max(up, ap.p("WPNAV_SPEED_UP") / 100.0),
            descent_mps=max(dn, ap.p("WPNAV_SPEED_DN") / 100.0), accel_xy_mps2=ap.p("WPNAV_ACCEL") / 100.0,
            accel_z_mps2=ap.p("PILOT_ACCEL_Z") / 100.0, tau_s=ap.p("MOCK_TAU_S"))

    def land_rate_mps(self, ap: Autopilot, height_m: float) -> float:
        if height_m < ap.p("LAND_ALT_LOW") / 100.0:
            return ap.p("LAND_SPEED") / 100.0
        return (ap.p("LAND_SPEED_HIGH") or ap.p("WPNAV_SPEED_DN")) / 100.0

    def rtl_alt_m(self, ap: Autopilot) -> float:
        return ap.p("RTL_ALT") / 100.0

    def rtl_loiter_s(self, ap: Autopilot) -> float | None:
        return ap.p("RTL_LOIT_TIME") / 1000.0

    def rtl_final_m(self, ap: Autopilot) -> float:
        return ap.p("RTL_ALT_FINAL") / 100.0

    # -- failsafes --
    def capacity_mah(self, ap: Autopilot) -> float:
        return max(1.0, ap.p("BATT_CAPACITY"))

    def new_battery_levels(self) -> ArduPilotLevels:
        return ArduPilotLevels()

    def battery(self, ap: Autopilot) -> None:
        level = ap.battery_levels.update(ap.now_s, ap.battery, self.capacity_mah(ap), ap.p("BATT_LOW_VOLT"),
                                         ap.p("BATT_CRT_VOLT"), ap.p("BATT_LOW_MAH"), ap.p("BATT_CRT_MAH"), ap.p("BATT_LOW_TIMER"))
        if level is None:
            return
        ap.in_failsafe = True
        b = ap.battery
        ap.statustext(SEVERITY_CRITICAL if level == "critical" else SEVERITY_WARNING,
                      f"Battery 1 is {level} {b.voltage_v:.2f}V used {b.used_mah:.0f} mAh")
        act = int(ap.p("BATT_FS_CRT_ACT" if level == "critical" else "BATT_FS_LOW_ACT"))
        ap.event(f"battery_{level}", action=act, voltage_v=round(b.voltage_v, 3), level=level)
        if act == 5:
            ap.disarm(force=True, reason="battery_terminate")
        elif act in BATTERY_TARGET:
            self.failsafe_mode(ap, BATTERY_TARGET[act], f"battery_{level}")

    def fence(self, ap: Autopilot, dist_m: float, alt_m: float) -> None:
        if not ap.p("FENCE_ENABLE"):
            return
        ftype = int(ap.p("FENCE_TYPE"))
        tr = ap.fence_monitor.check(dist_m, alt_m, ap.p("FENCE_RADIUS") if ftype & 2 else None,
                                    ap.p("FENCE_ALT_MAX") if ftype & 1 else None)
        if tr is None:
            return
        if tr[0] == "clear":
            ap.event("fence_clear")
            return
        act = int(ap.p("FENCE_ACTION"))
        ap.statustext(SEVERITY_CRITICAL, f"Fence Breached: {'Circle' if tr[1] == 'circle' else 'Max Alt'}")
        ap.event("fence_breach", kind=tr[1], distance_m=round(dist_m, 2), alt_m=round(alt_m, 2), action=act)
        if act in FENCE_TARGET and ap.behaviour not in ("land", "rtl"):
            self.failsafe_mode(ap, FENCE_TARGET[act], "fence_breach")

    def link_loss(self, ap: Autopilot) -> None:
        action = int(ap.p("FS_GCS_ENABLE"))
        if action == 0 or ap.landed:
            return
        mon = ap.link_monitor
        last = mon.last_heard_s([ap.controller] if ap.controller else None, int(ap.p("SYSID_MYGCS")))
        tr = mon.check(ap.now_s, last, ap.p("FS_GCS_TIMEOUT"))
        if tr is None:
            return
        if tr[0] == "regained":
            ap.in_failsafe = ap.battery_levels.level != "ok"
            ap.event("gcs_heartbeat_regained")
            return
        ap.in_failsafe = True
        ap.statustext(SEVERITY_CRITICAL, "GCS Failsafe")
        ap.event("gcs_heartbeat_lost", age_s=round(tr[1], 3), action=action)
        if action in GCS_FAILSAFE_TARGET:
            self.failsafe_mode(ap, GCS_FAILSAFE_TARGET[action], "gcs_heartbeat_lost")

    def ekf_check_enabled(self, ap: Autopilot) -> bool:
        return ap.p("FS_EKF_THRESH") > 0

    def ekf_failsafe(self, ap: Autopilot, transition: str) -> None:
        if transition == "cleared":
            ap.event("ekf_failsafe_cleared")
            return
        ap.in_failsafe = True
        ap.statustext(SEVERITY_CRITICAL, "EKF variance")
        action = int(ap.p("FS_EKF_ACTION"))
        ap.event("ekf_failsafe", action=action)
        if ap.mode not in AP_NEEDS_POSITION and action != 3:
            return  # failsafe_ekf_event: no action in a mode that does not need a position
        target = AP_MODES["ALT_HOLD"] if action == 2 else AP_MODES["LAND"]
        if ap.mode != target and not ap.landed:
            ap.enter_mode(target, "ekf_failsafe")

    def auto_disarm(self, ap: Autopilot) -> None:
        if not ap.landed:
            return
        if ap.behaviour == "land" or ap.control.rtl_phase == "land":
            ap.disarm(reason="landed")  # mode_land.cpp: disarm on touchdown
            return
        since = ap.ground_since_s if ap.ground_since_s is not None else ap.arm_time_s
        delay = ap.p("DISARM_DELAY")
        if delay > 0 and ap.now_s - since >= delay:
            ap.disarm(reason="auto_disarm")

    # -- reporting --
    def base_mode(self, ap: Autopilot) -> int:
        flags = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
                 | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED)
        # GCS_MAVLINK_Copter::base_mode: GUIDED_ENABLED while the horizontal position controller runs
        if ap.armed and not ap.landed and ap.behaviour in ("guided", "hold", "rtl", "land", "brake"):
            flags |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if ap.armed:
            flags |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        return flags

    def system_status(self, ap: Autopilot) -> int:
        if ap.in_failsafe and ap.armed:
            return mavlink.MAV_STATE_CRITICAL
        return mavlink.MAV_STATE_STANDBY if ap.landed else mavlink.MAV_STATE_ACTIVE

    def sys_status_bits(self, ap: Autopilot) -> tuple[int, int, int]:
        """GCS::update_sensor_status_flags and AC_Fence::sys_status_present/enabled/failed."""
        est = ap.estimator
        present = BASE_SENSORS | CONTROL_SENSORS | mavlink.MAV_SYS_STATUS_PREARM_CHECK
        enabled = present & ~(mavlink.MAV_SYS_STATUS_AHRS | mavlink.MAV_SYS_STATUS_PREARM_CHECK)
        health = BASE_SENSORS | CONTROL_SENSORS
        if est.started:
            enabled |= mavlink.MAV_SYS_STATUS_AHRS
        if not est.attitude_ok:
            health &= ~mavlink.MAV_SYS_STATUS_AHRS
        if not est.sensors_ok:
            health &= ~IMU
        if not est.fix:
            health &= ~mavlink.MAV_SYS_STATUS_SENSOR_GPS
            if not est.gps_present:
                present &= ~mavlink.MAV_SYS_STATUS_SENSOR_GPS
                enabled &= ~mavlink.MAV_SYS_STATUS_SENSOR_GPS
        if ap.battery_levels.level != "ok":
            health &= ~mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
        if ap.p("ARMING_CHECK") != 0:
            enabled |= mavlink.MAV_SYS_STATUS_PREARM_CHECK
            if ap.armed or not self.arm_failures(ap, forced=False, arming=False):
                health |= mavlink.MAV_SYS_STATUS_PREARM_CHECK
        fence_types = int(ap.p("FENCE_TYPE")) & 0b1011  # max alt, circle, min alt (polygon needs a fence upload)
        if fence_types:
            present |= mavlink.MAV_SYS_STATUS_GEOFENCE
            if ap.p("FENCE_ENABLE") and int(ap.p("FENCE_ACTION")) != 0:
                enabled |= mavlink.MAV_SYS_STATUS_GEOFENCE
            if not ap.fence_monitor.breached:
                health |= mavlink.MAV_SYS_STATUS_GEOFENCE
        else:
            health |= mavlink.MAV_SYS_STATUS_GEOFENCE  # not present: never failed
        return present, enabled, health

    def autopilot_version(self, ap: Autopilot) -> Any:
        caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT | mavlink.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMPASS_CALIBRATION | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
                | mavlink.MAV_PROTOCOL_CAPABILITY_FTP | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY)
        return mavlink.MAVLink_autopilot_version_message(
            caps, (4 << 24) | (5 << 16) | (5 << 8) | 255, 0, 0, 0, [0x6d, 0x6f, 0x63, 0x6b, 0, 0, 0, 0], [0] * 8, [0] * 8,
            0x1209, 0x5741, 0x4D4F434B0000 + ap.sysid, [0] * 18)

    def estimator_status(self, ap: Autopilot) -> Any:
        est = ap.estimator
        if not est.started:
            return None
        vel, pos_h, pos_v = est.variances()
        return mavlink.MAVLink_ekf_status_report_message(est.flags(), vel, pos_h, pos_v, 0.02 if est.attitude_ok else 0.0, 0.0, 0.0)

    def global_position_available(self, ap: Autopilot) -> bool:
        return ap.estimator.position_msg_ok
