"""What the two flavours share: MAVLink result codes, severities, the policy interface.

A flavour is the autopilot-specific policy (ArduCopter 4.5 in ardupilot.py, PX4 1.14 in
px4.py): mode numbers and what each does, arming and pre-arm checks with their wording,
take-off, setpoint acceptance, failsafe actions, heartbeat flags, SYS_STATUS bits, the
default streams and the version message. The core (autopilot.py) asks it; it keeps no
state of its own beyond what a real autopilot keeps for reporting.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mock_vehicle.estimator import BootTimeline
from mock_vehicle.params import Spec
from mock_vehicle.physics import Limits

if TYPE_CHECKING:
    from mock_vehicle.autopilot import Autopilot
    from mock_vehicle.setpoints import Target

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
TEMP_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = mavlink.MAV_RESULT_DENIED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
FAILED = mavlink.MAV_RESULT_FAILED

SEVERITY_CRITICAL, SEVERITY_ERROR, SEVERITY_WARNING, SEVERITY_NOTICE, SEVERITY_INFO = 2, 3, 4, 5, 6

BASE_SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_AHRS | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
)
CONTROL_SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
)
IMU = mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL


def finite(*values: float) -> bool:
    """All values are finite floats."""
    return all(math.isfinite(v) for v in values)


class Flavour:
    """Policy interface; see ardupilot.py and px4.py for the two implementations."""

    name = ""
    autopilot_type = 0
    timeline: BootTimeline
    params: dict[str, Spec]
    bytewise = False
    initial_mode = 0
    mode_names: dict[int, str] = {}
    behaviours: dict[int, str] = {}
    land_mode = 0
    rtl_mode = 0
    loiter_mode = 0
    arm_force_magic = 21196.0
    disarm_force_magic = 21196.0
    sysid_param = ""
    streams_data_groups = False  # REQUEST_DATA_STREAM understood
    disarm_refused_result = FAILED
    request_unavailable_result = ACCEPTED  # REQUEST_MESSAGE for a message that cannot be sent now
    estimator_msg_id = 0

    def boot(self, ap: Autopilot) -> None:
        """Reset the flavour's reporting state at power-on."""

    def mode_entered(self, ap: Autopilot) -> None:
        """After a mode change (flavour-specific set-up)."""

    def failsafe_mode(self, ap: Autopilot, target: int, reason: str) -> None:
        """Enter a failsafe mode: on the ground disarm instead; never leave LAND for RTL; no position: LAND."""
        if ap.landed:
            if ap.armed:
                ap.disarm(force=True, reason=reason)
            return
        if ap.mode in (self.land_mode, target):
            return
        if target != self.land_mode and ap.behaviour == "rtl":
            return
        if self.behaviour(target) in ("rtl", "hold", "brake", "guided") and not ap.position_ok():
            target = self.land_mode
        ap.enter_mode(target, reason)

    def battery_drain(self, ap: Autopilot, dt_s: float) -> None:
        """Current draw: idle disarmed, a little armed on the ground, hover current scaled with speed in flight."""
        if not ap.armed:
            current = 0.6
        elif ap.landed:
            current = 3.0
        else:
            vn, ve, vd = ap.body.velocity_ned_mps
            current = ap.p("MOCK_HOVER_A") * (1.0 + 0.03 * math.hypot(vn, ve) + 0.1 * max(0.0, -vd))
        if ap.faults is not None:
            current += ap.faults.battery_extra_a
        ap.battery.update(dt_s, current, int(ap.p("MOCK_BATT_CELLS")), self.capacity_mah(ap))

    def capacity_mah(self, ap: Autopilot) -> float:
        raise NotImplementedError

    def new_battery_levels(self) -> Any:
        raise NotImplementedError

    def ekf_check_enabled(self, ap: Autopilot) -> bool:
        return False

    def reposition(self, ap: Autopilot, target: tuple[float, float, float], p: list[float], src: tuple[int, int]) -> int:
        raise NotImplementedError

    # -- modes --
    def behaviour(self, mode: int) -> str:
        """What a mode does: guided, offboard, hold, brake, land, rtl, takeoff, hover."""
        return self.behaviours.get(mode, "hover")

    def decode_set_mode(self, p: list[float]) -> tuple[int | None, int]:
        """(custom_mode or None, result when None) from DO_SET_MODE params."""
        raise NotImplementedError

    def mode_allowed(self, ap: Autopilot, mode: int) -> int:
        """MAV_RESULT for switching to mode now (sends the refusal STATUSTEXT)."""
        raise NotImplementedError

    # -- arming --
    def arm_failures(self, ap: Autopilot, forced: bool) -> list[str]:
        """Reasons arming is refused now, without prefix (empty: may arm)."""
        raise NotImplementedError

    def refuse_arm(self, ap: Autopilot, reasons: list[str]) -> int:
        """Report refused arming (STATUSTEXTs); returns the MAV_RESULT."""
        raise NotImplementedError

    def prearm_healthy(self, ap: Autopilot) -> bool:
        """SYS_STATUS pre-arm health bit: armed or all checks pass for the current mode."""
        return ap.armed or not self.arm_failures(ap, forced=False)

    def periodic(self, ap: Autopilot) -> None:
        """Once per second: periodic reports (ArduPilot's PreArm messages)."""

    def disarm_refused_text(self) -> str:
        raise NotImplementedError

    def on_armed(self, ap: Autopilot, forced: bool) -> None:
        """After arming (messages)."""

    def on_disarmed(self, ap: Autopilot, reason: str) -> None:
        """After disarming (messages)."""

    # -- take-off, setpoints, completion --
    def takeoff(self, ap: Autopilot, p: list[float], frame: int | None, src: tuple[int, int]) -> int:
        raise NotImplementedError

    def takeoff_complete(self, ap: Autopilot) -> None:
        """The take-off climb reached its altitude."""

    def accept_target(self, ap: Autopilot, target: Target, src: tuple[int, int]) -> None:
        raise NotImplementedError

    def reject_target(self, ap: Autopilot, reason: str) -> None:
        """A setpoint that could not be decoded ("frame" or "invalid")."""

    def setpoint_frames(self) -> tuple[int, ...]:
        raise NotImplementedError

    def setpoints_ignored(self, ap: Autopilot) -> bool:
        """Setpoints silently ignored in the current mode (no ACK)."""
        return False

    def offboard_lost(self, ap: Autopilot) -> None:
        """PX4 only: the offboard setpoint stream stopped for COM_OF_LOSS_T."""

    # -- motion parameters --
    def limits(self, ap: Autopilot, speed_override_mps: float | None) -> Limits:
        raise NotImplementedError

    def land_rate_mps(self, ap: Autopilot, height_m: float) -> float:
        raise NotImplementedError

    def rtl_alt_m(self, ap: Autopilot) -> float:
        raise NotImplementedError

    def rtl_descend_m(self, ap: Autopilot) -> float | None:
        return None

    def rtl_loiter_s(self, ap: Autopilot) -> float | None:
        raise NotImplementedError

    def rtl_final_m(self, ap: Autopilot) -> float:
        return 0.0

    # -- failsafes --
    def battery(self, ap: Autopilot) -> None:
        """Check the battery levels and act."""
        raise NotImplementedError

    def fence(self, ap: Autopilot, dist_m: float, alt_m: float) -> None:
        """Check the geofence and act."""
        raise NotImplementedError

    def link_loss(self, ap: Autopilot) -> None:
        """Check the ground-station heartbeat and act."""
        raise NotImplementedError

    def ekf_failsafe(self, ap: Autopilot, transition: str) -> None:
        """The EKF check tripped ("failsafe") or recovered ("cleared")."""

    def auto_disarm(self, ap: Autopilot) -> None:
        raise NotImplementedError

    # -- reporting --
    def base_mode(self, ap: Autopilot) -> int:
        raise NotImplementedError

    def system_status(self, ap: Autopilot) -> int:
        raise NotImplementedError

    def sys_status_bits(self, ap: Autopilot) -> tuple[int, int, int]:
        """(present, enabled, health) of SYS_STATUS."""
        raise NotImplementedError

    def default_streams(self) -> dict[int, float]:
        """msg_id -> interval (s) streamed on every link from boot."""
        return {}

    def autopilot_version(self, ap: Autopilot) -> Any:
        raise NotImplementedError

    def estimator_status(self, ap: Autopilot) -> Any:
        """EKF_STATUS_REPORT (ArduPilot) or ESTIMATOR_STATUS (PX4); None before the filter runs."""
        raise NotImplementedError

    def global_position_available(self, ap: Autopilot) -> bool:
        """GLOBAL_POSITION_INT may be sent now."""
        raise NotImplementedError
