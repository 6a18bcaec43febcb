"""Sans-IO autopilot core: decoded MAVLink messages and the time in, messages out.

`Autopilot.receive(msg, now_s, link_id)` handles one decoded pymavlink message
(replies go to the outbox addressed to that link); `Autopilot.tick(now_s)` advances
the vehicle (physics, modes, failsafes, streams) and returns the outbox as a list of
`(link_id | None, message)`, None meaning every link. No sockets, no sleeping, no
clock of its own: `now_s` is whatever monotonic time the caller uses.

Behaviour follows ArduCopter 4.5 (flavour "ardupilot") or PX4 1.14 multicopter
(flavour "px4") for the messages implemented; see docs in mock_vehicle/README.md.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mock_vehicle import params as P
from mock_vehicle.faults import VehicleFaults
from mock_vehicle.physics import Body, Limits
from mock_vehicle.geo import NedToGeodetic
from shiner_uav.core.geodesy import GeoPoint, geodetic_to_ned

ARDUPILOT = "ardupilot"
PX4 = "px4"
FLAVOURS = (ARDUPILOT, PX4)

# --- ArduCopter modes (ArduCopter/mode.h) ---
AP_MODES = {
    "STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6,
    "CIRCLE": 7, "LAND": 9, "DRIFT": 11, "SPORT": 13, "FLIP": 14, "AUTOTUNE": 15, "POSHOLD": 16,
    "BRAKE": 17, "THROW": 18, "AVOID_ADSB": 19, "GUIDED_NOGPS": 20, "SMART_RTL": 21,
}
AP_MODE_NAMES = {v: k for k, v in AP_MODES.items()}
# what each supported mode does in the emulator
AP_BEHAVIOUR = {
    0: "hover", 2: "hover", 4: "guided", 5: "hold", 6: "rtl", 9: "land", 16: "hold", 17: "brake", 21: "rtl",
}
AP_NEEDS_POSITION = {4, 5, 6, 16, 17, 21}
AP_ARMABLE = {0, 2, 4, 5, 16, 17}

# --- PX4 modes (px4_custom_mode.h): custom_mode = main << 16 | sub << 24 ---
PX4_MAIN = {"MANUAL": 1, "ALTCTL": 2, "POSCTL": 3, "AUTO": 4, "ACRO": 5, "OFFBOARD": 6, "STABILIZED": 7}
PX4_SUB = {"READY": 1, "TAKEOFF": 2, "LOITER": 3, "MISSION": 4, "RTL": 5, "LAND": 6}


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4 custom_mode for a main mode and an AUTO sub mode."""
    return (main << 16) | (sub << 24)


PX4_OFFBOARD = px4_custom_mode(6)
PX4_TAKEOFF = px4_custom_mode(4, 2)
PX4_HOLD = px4_custom_mode(4, 3)
PX4_MISSION = px4_custom_mode(4, 4)
PX4_RTL = px4_custom_mode(4, 5)
PX4_LAND = px4_custom_mode(4, 6)
PX4_POSCTL = px4_custom_mode(3)
PX4_ALTCTL = px4_custom_mode(2)
PX4_MANUAL = px4_custom_mode(1)
PX4_MODE_NAMES = {
    PX4_OFFBOARD: "OFFBOARD", PX4_TAKEOFF: "TAKEOFF", PX4_HOLD: "HOLD", PX4_MISSION: "MISSION",
    PX4_RTL: "RTL", PX4_LAND: "LAND", PX4_POSCTL: "POSCTL", PX4_ALTCTL: "ALTCTL", PX4_MANUAL: "MANUAL",
    px4_custom_mode(5): "ACRO", px4_custom_mode(7): "STABILIZED",
}
PX4_BEHAVIOUR = {PX4_OFFBOARD: "offboard", PX4_TAKEOFF: "takeoff", PX4_HOLD: "hold", PX4_RTL: "rtl", PX4_LAND: "land"}
PX4_ARMABLE = {PX4_HOLD, PX4_OFFBOARD, PX4_TAKEOFF}

# --- SET_POSITION_TARGET type_mask bits (common.xml POSITION_TARGET_TYPEMASK) ---
POS_IGNORE = 0b111
VEL_IGNORE = 0b111 << 3
ACC_IGNORE = 0b111 << 6
FORCE_SET = 1 << 9
YAW_IGNORE = 1 << 10
YAW_RATE_IGNORE = 1 << 11

ARM_FORCE_MAGIC = 2989.0
DISARM_FORCE_MAGIC = 21196.0

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
TEMP_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = mavlink.MAV_RESULT_DENIED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
FAILED = mavlink.MAV_RESULT_FAILED

# message ids this vehicle can stream
HEARTBEAT = 0
SYS_STATUS = 1
SYSTEM_TIME = 2
GPS_RAW_INT = 24
ATTITUDE = 30
LOCAL_POSITION_NED = 32
GLOBAL_POSITION_INT = 33
VFR_HUD = 74
BATTERY_STATUS = 147
AUTOPILOT_VERSION = 148
HOME_POSITION = 242
EXTENDED_SYS_STATE = 245
NAMED_VALUE_FLOAT = 251

DEFAULT_RATES_HZ = {
    SYS_STATUS: 1.0, SYSTEM_TIME: 1.0, GPS_RAW_INT: 2.0, ATTITUDE: 4.0, LOCAL_POSITION_NED: 5.0,
    GLOBAL_POSITION_INT: 5.0, VFR_HUD: 2.0, BATTERY_STATUS: 1.0, EXTENDED_SYS_STATE: 1.0, HOME_POSITION: 0.5,
}
# REQUEST_DATA_STREAM groups (ArduPilot GCS_MAVLink_Copter.cpp STREAM_* lists, the messages emulated)
DATA_STREAM_GROUPS = {
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: (SYS_STATUS, GPS_RAW_INT),
    mavlink.MAV_DATA_STREAM_POSITION: (GLOBAL_POSITION_INT, LOCAL_POSITION_NED),
    mavlink.MAV_DATA_STREAM_EXTRA1: (ATTITUDE,),
    mavlink.MAV_DATA_STREAM_EXTRA2: (VFR_HUD,),
    mavlink.MAV_DATA_STREAM_EXTRA3: (SYSTEM_TIME, BATTERY_STATUS, EXTENDED_SYS_STATE),
}

SEVERITY_CRITICAL, SEVERITY_ERROR, SEVERITY_WARNING, SEVERITY_NOTICE, SEVERITY_INFO = 2, 3, 4, 5, 6

SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_AHRS | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY | mavlink.MAV_SYS_STATUS_PREARM_CHECK
)


@dataclass
class Event:
    """Something the autopilot did, for the --events log."""

    time_s: float
    sysid: int
    event: str
    data: dict[str, Any] = field(default_factory=dict)


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


class Autopilot:
    """One emulated vehicle (component 1 of system `sysid`)."""

    def __init__(
        self,
        sysid: int,
        flavour: str,
        body: Body,
        origin: GeoPoint,
        *,
        params: dict[str, float] | None = None,
        field: Callable[[float, float], float] | None = None,
        sensor_name: str = "LIGHT",
        sensor_rate_hz: float = 5.0,
        faults: VehicleFaults | None = None,
        start_s: float = 0.0,
    ) -> None:
        if flavour not in FLAVOURS:
            raise ValueError(f"autopilot flavour must be one of {FLAVOURS}, got {flavour!r}")
        if not 1 <= sysid <= 255:
            raise ValueError(f"sysid must be 1-255, got {sysid}")
        if len(sensor_name.encode()) > 10:
            raise ValueError(f"sensor name must be at most 10 characters, got {sensor_name!r}")
        self.sysid = sysid
        self.flavour = flavour
        self.px4 = flavour == PX4
        self.body = body
        self.origin = origin
        self._to_geodetic = NedToGeodetic(origin.lat_deg, origin.lon_deg, origin.alt_m)
        self.field = field
        self.sensor_name = sensor_name.encode()
        self.faults = faults
        self.start_s = start_s
        self.params = P.ParamStore(P.PX4 if self.px4 else P.ARDUPILOT, bytewise=self.px4)
        self.params.set("MAV_SYS_ID" if self.px4 else "SYSID_THISMAV", sysid)
        for name, value in (params or {}).items():
            if name not in self.params:
                raise ValueError(f"unknown parameter {name!r} for {flavour}")
            self.params.set(name, value)

        self.outbox: list[tuple[int | None, Any]] = []
        self.events: list[Event] = []
        self.counters: dict[str, int] = {
            "messages_in": 0, "wrong_target": 0, "unknown_command": 0, "bad_setpoint": 0,
            "ignored_setpoint": 0, "unknown_param": 0, "ignored_message": 0, "rejected_command": 0,
        }
        self.armed = False
        self.landed = True
        self.dead = False
        self.mode = PX4_HOLD if self.px4 else AP_MODES["STABILIZE"]
        self.in_failsafe = False
        self._now = start_s
        self._last_tick_s: float | None = None
        self._arm_time_s = 0.0
        self._took_off = False
        self._landed_since_s: float | None = start_s
        self._hold_ned: tuple[float, float, float] | None = None
        self._takeoff_down: float | None = None
        self._takeoff_rate = 1.0
        # guided / offboard targets (true NED, origin frame)
        self._sp_kind = "none"  # none | vel | pos | posvel
        self._sp_vel = (0.0, 0.0, 0.0)
        self._sp_pos: tuple[float, float, float] | None = None
        self._sp_time_s: float | None = None
        self._sp_times: deque[float] = deque(maxlen=8)
        self._guided_timed_out = False
        self._offboard_lost = False
        self._yaw_rad = 0.0
        self._speed_override_mps: float | None = None
        self._rtl_phase = ""
        self._rtl_phase_s = 0.0
        self._rtl_down = 0.0
        self._rtl_from = (0.0, 0.0)
        self._px4_takeoff_down: float | None = None
        self._pending_sp: tuple[str, tuple[float, float, float], tuple[float, float, float] | None] | None = None
        self._brake_done = False
        # battery
        self._used_mah = 0.0
        self._current_a = 0.0
        self._voltage_v = 0.0
        self._batt_low = False
        self._batt_critical = False
        self._batt_emergency = False
        self._batt_low_since: float | None = None
        self._batt_crit_since: float | None = None
        # fence, heartbeats of peers
        self._fence_breached = False
        self._peer_heartbeat_s: dict[tuple[int, int], float] = {}
        self._controller: tuple[int, int] | None = None
        self._gcs_lost = False
        # GPS, home
        self._gps_fix = False
        self._ekf_origin_ned: tuple[float, float, float] | None = None
        self._home_ned: tuple[float, float, float] | None = None
        self._last_good_fix = True
        self._sensor_stuck_value: float | None = None
        self._sensor_stuck_window: float | None = None
        self._geo_cache_t: float | None = None
        self._geo_cache: tuple[float, float, float] = (0.0, 0.0, 0.0)
        # streams: id -> interval s; next due
        self._intervals: dict[int, float] = {HEARTBEAT: 1.0}
        if self.params["MOCK_STREAMS"]:
            for msg_id, hz in DEFAULT_RATES_HZ.items():
                self._intervals[msg_id] = 1.0 / hz
        if field is not None and sensor_rate_hz > 0:
            self._intervals[NAMED_VALUE_FLOAT] = 1.0 / sensor_rate_hz
        self._default_intervals = dict(self._intervals)
        self._next_due: dict[int, float] = {k: start_s for k in self._intervals}
        self._apply_limits()
        self._statustext_sent: set[str] = set()
        self._faults_active: dict[str, bool] = {}

    # ------------------------------------------------------------------ helpers
    @property
    def mode_name(self) -> str:
        """Mode as the link layer names it (GUIDED, OFFBOARD, HOLD, LAND, ...)."""
        names = PX4_MODE_NAMES if self.px4 else AP_MODE_NAMES
        return names.get(self.mode, f"UNKNOWN({self.mode})")

    @property
    def behaviour(self) -> str:
        """What the current mode does: guided, offboard, hold, brake, land, rtl, takeoff, hover."""
        return (PX4_BEHAVIOUR if self.px4 else AP_BEHAVIOUR).get(self.mode, "hover")

    def _p(self, name: str) -> float:
        return self.params[name]

    def _event(self, name: str, **data: Any) -> None:
        self.events.append(Event(self._now, self.sysid, name, data))

    def _send(self, msg: Any, link_id: int | None = None) -> None:
        self.outbox.append((link_id, msg))

    def statustext(self, severity: int, text: str, link_id: int | None = None) -> None:
        """Queue a STATUSTEXT (at most 50 characters)."""
        self._send(mavlink.MAVLink_statustext_message(severity, text.encode()[:50], 0, 0), link_id)

    def statustext_once(self, key: str, severity: int, text: str) -> None:
        """A STATUSTEXT sent only the first time for this key."""
        if key not in self._statustext_sent:
            self._statustext_sent.add(key)
            self.statustext(severity, text)

    def _t(self) -> float:
        """Seconds since this vehicle booted."""
        return self._now - self.start_s

    def t_since_boot_s(self) -> float:
        """Seconds since boot at the last receive/tick."""
        return self._t()

    def _boot_ms(self) -> int:
        return int(max(0.0, self._t()) * 1000) & 0xFFFFFFFF

    def _apply_limits(self) -> None:
        """Physics limits from the parameters (clamped to small positive minimums, as the
        autopilots clamp nonsense values, so a bad PARAM_SET cannot break the vehicle)."""
        def at_least(value: float, low: float) -> float:
            return value if math.isfinite(value) and value > low else low

        if self.px4:
            speed = self._speed_override_mps or self._p("MPC_XY_VEL_MAX")
            climb, descent = self._p("MPC_Z_VEL_MAX_UP"), self._p("MPC_Z_VEL_MAX_DN")
            accel_xy, accel_z = self._p("MPC_ACC_HOR"), self._p("MPC_ACC_UP_MAX")
        else:
            up = self._p("PILOT_SPEED_UP") / 100.0
            dn = self._p("PILOT_SPEED_DN") / 100.0 or up
            speed = self._speed_override_mps or self._p("WPNAV_SPEED") / 100.0
            climb = max(up, self._p("WPNAV_SPEED_UP") / 100.0)
            descent = max(dn, self._p("WPNAV_SPEED_DN") / 100.0)
            accel_xy, accel_z = self._p("WPNAV_ACCEL") / 100.0, self._p("PILOT_ACCEL_Z") / 100.0
        self.body.set_limits(Limits(
            speed_xy_mps=at_least(speed, 0.2), climb_mps=at_least(climb, 0.1), descent_mps=at_least(descent, 0.1),
            accel_xy_mps2=at_least(accel_xy, 0.5), accel_z_mps2=at_least(accel_z, 0.5),
            tau_s=at_least(self._p("MOCK_TAU_S"), 0.02),
        ))
        self.body.set_environment(
            (self._p("MOCK_WIND_N"), self._p("MOCK_WIND_E"), 0.0), abs(self._p("MOCK_GUST")), abs(self._p("MOCK_GPS_NOISE"))
        )

    def _pos(self) -> tuple[float, float, float]:
        return self.body.position_ned_m

    def _rel_alt_m(self) -> float:
        home = self._home_ned or self._pos()
        return home[2] - self._pos()[2]

    def _stopping_point(self) -> tuple[float, float, float]:
        n, e, d = self._pos()
        vn, ve, vd = self.body.velocity_ned_mps
        a = max(0.5, self.body.fleet.accel_xy[self.body.i])
        k = math.hypot(vn, ve) / (2 * a)
        return (n + vn * k, e + ve * k, d)

    def _position_ok(self) -> bool:
        return self._gps_fix and not (self.faults is not None and self.faults.gps_lost(self._t()))

    # ------------------------------------------------------------------ input
    def receive(self, msg: Any, now_s: float, link_id: int = 0) -> None:
        """Handle one decoded MAVLink message from link `link_id` at time now_s (s)."""
        if self.dead:
            return
        self._now = now_s
        self.counters["messages_in"] += 1
        mtype = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src[0] == self.sysid and src[1] == 1:
            return  # our own echo
        target = getattr(msg, "target_system", None)
        if target is not None and target not in (0, self.sysid):
            self.counters["wrong_target"] += 1
            return
        tcomp = getattr(msg, "target_component", None)
        if tcomp is not None and tcomp not in (0, 1):
            self.counters["wrong_target"] += 1
            return
        handler = self._HANDLERS.get(mtype)
        if handler is None:
            self.counters["ignored_message"] += 1
            return
        handler(self, msg, link_id, src)

    def _on_heartbeat(self, msg: Any, link_id: int, src: tuple[int, int]) -> None:
        self._peer_heartbeat_s[src] = self._now

    def _on_timesync(self, msg: Any, link_id: int, src: tuple[int, int]) -> None:
        if msg.tc1 == 0:
            self._send(mavlink.MAVLink_timesync_message(int(self._t() * 1e9), msg.ts1), link_id)

    def _on_command_long(self, msg: Any, link_id: int, src: tuple[int, int]) -> None:
        args = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        self._command(msg.command, args, link_id, src, frame=None)

    def _on_command_int(self, msg: Any, link_id: int, src: tuple[int, int]) -> None:
        args = [msg.param1, msg.param2, msg.param3, msg.param4, msg.x / 1e7, msg.y / 1e7, msg.z]
        self._command(msg.command, args, link_id, src, frame=msg.frame)

    def _ack(self, command: int, result: int, link_id: int, src: tuple[int, int]) -> None:
        if result != ACCEPTED:
            self.counters["rejected_command"] += 1
        self._send(mavlink.MAVLink_command_ack_message(command, result, 0, 0, src[0], src[1]), link_id)

    def _command(self, command: int, p: list[float], link_id: int, src: tuple[int, int], frame: int | None) -> None:
        handler = self._COMMANDS.get(command)
        if handler is None:
            self.counters["unknown_command"] += 1
            self._ack(command, UNSUPPORTED, link_id, src)
            return
        if (command == mavlink.MAV_CMD_NAV_TAKEOFF and frame is not None and not self.px4
                and frame != mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT):
            self._ack(command, DENIED, link_id, src)  # handle_MAV_CMD_NAV_TAKEOFF
            return
        result = handler(self, p, link_id, src)
        if result is not None:
            self._ack(command, result, link_id, src)

    # -- commands --
    def _cmd_set_mode(self, p: list[float], link_id: int, src: tuple[int, int]) -> int:
        base_mode = int(p[0]) if _finite(p[0]) else 0
        if not base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return UNSUPPORTED if not self.px4 else DENIED
        if self.px4:
            if not _finite(p[1], p[2]):
                return DENIED
            custom = px4_custom_mode(int(p[1]), int(p[2]) if int(p[1]) == 4 else 0)
        else:
            if not _finite(p[1]):
                return FAILED
            custom = int(p[1])
        return self.set_mode(custom, src)

    def _cmd_arm(self, p: list[float], link_id: int, src: tuple[int, int]) -> int:
        if not _finite(p[0]):
            return DENIED
        if p[0] == 1.0:
            return self.arm(force=p[1] == ARM_FORCE_MAGIC, src=src)
        if p[0] == 0.0:
            return self.disarm(force=p[1] == DISARM_FORCE_MAGIC)
        return DENIED

    def _cmd_takeoff(self, p: list[float], link_id: int, src: tuple[int, int]) -> int:
        if self.px4:
            return self._px4_takeoff(p[6], src)
        return self._ap_takeoff(p[6], must_navigate=p[2] == 0.0, src=src)

    def _cmd_land(self, p: list[float], link_id: int, src: tuple[int, int]) -> int:
        return self.set_mode(PX4_LAND if self.px4 else AP_MODES["LAND"], src)

    def _cmd_rtl(self, p: list[float], link_id: int, src: tuple[int, int]) -> int:
        return self.set_mode(PX4_RTL if self.px4 else AP_MODES["RTL"], src)

    def _cmd_loiter(self, p: list[float], link_id: int, src: tuple[int, int]) -> int:
        return self.set_mode(PX4_HOLD if self.px4 else AP_MODES["LOITER"], src)

    def _cmd_set_message_interval(self, p: list[float], link_id: int, src: tuple[int, int]) -> int:
        if not _finite(p[0], p[1]):
            return FAILED
        msg_id, interval_us = int(p[0]), p[1]
        if msg_id not in self._BUILDERS or msg_id in (AUTOPILOT_VERSION,):
            return FAILED
        if interval_us < 0:
            self._intervals.pop(msg_id, None)
        elif interval_us == 0:
            if msg_id in self._default_intervals:
                self._intervals[msg_id] = self._default_intervals[msg_id]
            else:
                self._intervals.pop(msg_id, None)
        else:
            self._intervals[msg_id] = max(interval_us / 1e6, 0.002)
            self._next_due[msg_id] = self._now
        return ACCEPTED

    def _cmd_get_message_interval(self, p: list[float], link_id: int, src: tuple[int, int]) -> int:
        if not _finite(p[0]) or int(p[0]) not in self._BUILDERS:
            return FAILED
        msg_id = int(p[0])
        interval = self._intervals.get(msg_id)
        us = -1 if interval is None else int(interval * 1e6)
        self._ack(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, ACCEPTED, link_id, src)
        self._send(mavlink.MAVLink_message_interval_message(msg_id, us), link_id)
        return None  # type: ignore[return-value]

    def _cmd_request_message(self, p: list[float], link_id: int, src: tuple[int, int]) -> int | None:
        if not _finite(p[0]):
            return FAILED
        msg_id = int(p[0])
        builder = self._BUILDERS.get(msg_id)
        if builder is None:
            return FAILED
        msg = builder(self)
        if msg is None:
            return FAILED
        self._ack(mavlink.MAV_CMD_REQUEST_MESSAGE, ACCEPTED, link_id, src)
        self._send(msg, link_id)
        return None

    def _cmd_request_capabilities(self, p: list[float], link_id: int, src: tuple[int, int]) -> int | None:
        if p[0] != 1.0:
            return ACCEPTED
        self._ack(mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, ACCEPTED, link_id, src)
        self._send(self._msg_autopilot_version(), link_id)
        return None

    def _cmd_change_speed(self, p: list[float], link_id: int, src: tuple[int, int]) -> int:
        speed = p[1]
        if not _finite(speed, p[0]) or speed <= 0.0:
            return DENIED  # target speed must be larger than zero
        if int(p[0]) not in (0, 1):  # only ground (and air-as-ground) speed is emulated
            return FAILED
        self._speed_override_mps = speed
        self._apply_limits()
        return ACCEPTED

    def _cmd_reposition(self, p: list[float], link_id: int, src: tuple[int, int]) -> int:
        lat, lon, alt = p[4], p[5], p[6]
        if not _finite(lat, lon) or not (-90 <= lat <= 90 and -180 <= lon <= 180):
            return DENIED
        if not self.armed or self.landed or not self._position_ok():
            return TEMP_REJECTED if self.px4 else FAILED
        n, e, d = geodetic_to_ned(lat, lon, alt if _finite(alt) else self.origin.alt_m - self._pos()[2], self.origin)
        target = (float(n), float(e), float(d))
        if self.px4:
            result = self.set_mode(PX4_HOLD, src)
            if result == ACCEPTED:
                self._hold_ned = target
            return result
        if self.mode != AP_MODES["GUIDED"]:
            if not (_finite(p[1]) and int(p[1]) & 1):  # MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
                return DENIED
            if self.set_mode(AP_MODES["GUIDED"], src) != ACCEPTED:
                return FAILED
        self._set_guided_target("pos", (0.0, 0.0, 0.0), target)
        return ACCEPTED

    # -- mode, arming, takeoff (also called by failsafes) --
    def set_mode(self, custom_mode: int, src: tuple[int, int] | None = None, reason: str = "command") -> int:
        """Switch mode; returns a MAV_RESULT."""
        if self.px4:
            result = self._px4_mode_allowed(custom_mode)
        else:
            result = self._ap_mode_allowed(custom_mode)
        if result != ACCEPTED:
            return result
        if src is not None:
            self._controller = src
        if custom_mode == self.mode and self.behaviour in ("guided", "offboard"):
            return ACCEPTED
        self._enter_mode(custom_mode, reason)
        return ACCEPTED

    def _ap_mode_allowed(self, mode: int) -> int:
        if mode not in AP_BEHAVIOUR:
            self.statustext(SEVERITY_WARNING, "Flight mode change failed")
            return FAILED
        if mode in AP_NEEDS_POSITION and not self._position_ok():
            self.statustext(SEVERITY_WARNING, f"Flight mode change failed {AP_MODE_NAMES[mode]}")
            return FAILED
        return ACCEPTED

    def _px4_mode_allowed(self, mode: int) -> int:
        if mode not in PX4_MODE_NAMES:
            return DENIED
        if mode in (PX4_POSCTL, PX4_ALTCTL, PX4_MANUAL, px4_custom_mode(5), px4_custom_mode(7)):
            self.statustext(SEVERITY_CRITICAL, "Switching to mode not possible: no RC")
            return TEMP_REJECTED
        if mode == PX4_MISSION:
            self.statustext(SEVERITY_CRITICAL, "No valid mission available")
            return TEMP_REJECTED
        if not self._position_ok():
            self.statustext(SEVERITY_CRITICAL, "Switching to mode not possible: no position")
            return TEMP_REJECTED
        if mode == PX4_OFFBOARD and not self._offboard_signal():
            self.statustext(SEVERITY_CRITICAL, "Switching to Offboard is currently not available")
            return TEMP_REJECTED
        if mode == PX4_TAKEOFF and (not self.armed or not self.landed):
            return TEMP_REJECTED
        return ACCEPTED

    def _enter_mode(self, mode: int, reason: str) -> None:
        old = self.mode_name
        self.mode = mode
        behaviour = self.behaviour
        self._rtl_phase = ""
        self._brake_done = False
        if behaviour not in ("guided", "offboard") or self.landed:
            self._sp_kind = "none"
        if not self.landed:
            self._takeoff_down = None
        self._hold_ned = self._stopping_point() if not self.landed else None
        if behaviour == "guided" and not self.landed:
            self._sp_kind = "pos"
            self._sp_pos = self._hold_ned
            self._sp_vel = (0.0, 0.0, 0.0)
            self._sp_time_s = self._now
        if behaviour == "offboard":
            self._offboard_lost = False
            self._apply_offboard_pending()
        if behaviour == "rtl" and not self.landed:
            self._rtl_begin()
        if behaviour == "takeoff":
            self._start_px4_takeoff_climb()
        self._event("mode_change", mode=self.mode_name, previous=old, reason=reason)

    def _arm_checks(self) -> str | None:
        checks = self.px4 or self._p("ARMING_CHECK") != 0
        if checks and not self._position_ok():
            return "Arming denied: no valid global position" if self.px4 else "PreArm: Need 3D Fix"
        if checks and self._batt_critical:
            return "Arming denied: battery critical" if self.px4 else "PreArm: Battery critical"
        if self.px4:
            if self.mode not in PX4_ARMABLE:
                return "Arming denied: not possible in this mode"
            if self.mode == PX4_OFFBOARD and not self._offboard_signal():
                return "Arming denied: no offboard signal"
        elif self.mode not in AP_ARMABLE:
            return "PreArm: Mode not armable"
        return None

    def arm(self, force: bool = False, src: tuple[int, int] | None = None) -> int:
        """Arm (pre-arm checks unless forced); returns a MAV_RESULT."""
        if self.armed:
            return ACCEPTED
        if not force:
            failure = self._arm_checks()
            if failure is not None:
                self.statustext(SEVERITY_CRITICAL, failure)
                return TEMP_REJECTED if self.px4 else FAILED
        self.armed = True
        if src is not None:
            self._controller = src
        self._arm_time_s = self._now
        self._took_off = False
        self._landed_since_s = self._now
        if self._gps_fix and self.landed:
            self._home_ned = self._pos()  # home is reset to where the vehicle arms
        self.body.set_motors(True)
        if self.px4:
            self.statustext(SEVERITY_INFO, "Armed by external command")
        self._event("arm", forced=force)
        return ACCEPTED

    def disarm(self, force: bool = False, reason: str = "command") -> int:
        """Disarm (refused in the air unless forced); returns a MAV_RESULT."""
        if not self.armed:
            return ACCEPTED
        if not self.landed and not force:
            self.statustext(SEVERITY_CRITICAL, "Disarming denied: not landed" if self.px4 else "Disarm: vehicle is flying")
            return TEMP_REJECTED if self.px4 else FAILED
        self.armed = False
        self._takeoff_down = None
        self._sp_kind = "none"
        self.body.set_motors(False)
        self.body.command((0.0, 0.0, 0.0))
        if self.px4:
            self.statustext(SEVERITY_INFO, "Disarmed by " + ("auto disarm" if reason != "command" else "external command"))
        self._event("disarm", reason=reason)
        return ACCEPTED

    def _ap_takeoff(self, alt_m: float, must_navigate: bool, src: tuple[int, int]) -> int:
        # Mode::do_user_takeoff: armed, landed, mode with user takeoff, target above the vehicle
        if not _finite(alt_m) or not self.armed or not self.landed:
            return FAILED
        behaviour = self.behaviour
        if behaviour == "guided" or self.mode in (AP_MODES["LOITER"], AP_MODES["POSHOLD"]):
            pass
        elif self.mode == AP_MODES["ALT_HOLD"] and not must_navigate:
            pass
        else:
            return FAILED
        home = self._home_ned or self._pos()
        target_down = home[2] - alt_m
        if target_down >= self._pos()[2] - 0.01:
            return FAILED
        self._controller = src
        self._start_takeoff(target_down, max(0.5, self._p("WPNAV_SPEED_UP") / 100.0), alt_m)
        return ACCEPTED

    def _px4_takeoff(self, alt_amsl_m: float, src: tuple[int, int]) -> int:
        if not self.armed or not self.landed or not self._position_ok():
            self.statustext(SEVERITY_CRITICAL, "Takeoff denied")
            return TEMP_REJECTED
        home = self._home_ned or self._pos()
        if _finite(alt_amsl_m):
            target_down = self.origin.alt_m - alt_amsl_m
        else:
            target_down = home[2] - self._p("MIS_TAKEOFF_ALT")
        target_down = min(target_down, home[2] - 1.0)
        self._controller = src
        self._px4_takeoff_down = target_down
        self._enter_mode(PX4_TAKEOFF, "command")
        return ACCEPTED

    def _start_px4_takeoff_climb(self) -> None:
        home = self._home_ned or self._pos()
        target = self._px4_takeoff_down if self._px4_takeoff_down is not None else home[2] - self._p("MIS_TAKEOFF_ALT")
        self._px4_takeoff_down = None
        self._start_takeoff(target, max(0.5, self._p("MPC_TKO_SPEED")), home[2] - target)

    def _start_takeoff(self, target_down: float, rate_mps: float, alt_m: float) -> None:
        n, e, _ = self._pos()
        self._takeoff_down = target_down
        self._takeoff_rate = rate_mps
        self._hold_ned = (n, e, target_down)
        self.landed = False
        self._took_off = True
        self._landed_since_s = None
        self._sp_kind = "none"
        self._event("takeoff", alt_m=round(alt_m, 2))

    # -- setpoints --
    def _on_set_position_target_local_ned(self, msg: Any, link_id: int, src: tuple[int, int]) -> None:
        frame = msg.coordinate_frame
        mask = msg.type_mask
        if self.px4:
            ok_frames = (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED)
        else:
            if self.behaviour != "guided":
                self.counters["ignored_setpoint"] += 1
                return
            ok_frames = (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_OFFSET_NED, mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED)
        if frame not in ok_frames:
            self.counters["bad_setpoint"] += 1
            if not self.px4:
                self._guided_stop()
            return
        if mask & FORCE_SET and not mask & ACC_IGNORE:
            return self._bad_setpoint()  # force inputs are not supported: input invalid, stop
        pos_ignore, vel_ignore = bool(mask & POS_IGNORE), bool(mask & VEL_IGNORE)
        pos = vel = None
        cur = self._pos()
        yaw = self._yaw_rad
        if not pos_ignore:
            if not _finite(msg.x, msg.y, msg.z) or max(abs(msg.x), abs(msg.y), abs(msg.z)) > 1e6:
                return self._bad_setpoint()
            x, y = msg.x, msg.y
            if frame in (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED):
                x, y = x * math.cos(yaw) - y * math.sin(yaw), x * math.sin(yaw) + y * math.cos(yaw)
            if frame == mavlink.MAV_FRAME_LOCAL_NED:
                org = self._ekf_origin_ned or cur
                pos = (org[0] + x, org[1] + y, org[2] + msg.z)
            else:
                pos = (cur[0] + x, cur[1] + y, cur[2] + msg.z)
        if not vel_ignore:
            if not _finite(msg.vx, msg.vy, msg.vz) or max(abs(msg.vx), abs(msg.vy), abs(msg.vz)) > 1000.0:
                return self._bad_setpoint()  # sane_vel_or_acc_vector()
            vx, vy = msg.vx, msg.vy
            if frame in (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED):
                vx, vy = vx * math.cos(yaw) - vy * math.sin(yaw), vx * math.sin(yaw) + vy * math.cos(yaw)
            vel = (vx, vy, msg.vz)
        if not mask & YAW_IGNORE and _finite(msg.yaw):
            body = frame in (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED)
            self._yaw_rad = self._wrap(yaw + msg.yaw if body else msg.yaw)
        self._accept_setpoint(pos, vel, src)

    def _on_set_position_target_global_int(self, msg: Any, link_id: int, src: tuple[int, int]) -> None:
        if not self.px4 and self.behaviour != "guided":
            self.counters["ignored_setpoint"] += 1
            return
        mask = msg.type_mask
        if mask & FORCE_SET and not mask & ACC_IGNORE:
            return self._bad_setpoint()
        frames_rel = (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                      mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)
        frames_abs = (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT)
        if msg.coordinate_frame not in frames_rel + frames_abs:
            self.counters["bad_setpoint"] += 1
            if not self.px4:
                self._guided_stop()
            return
        pos = vel = None
        if not mask & POS_IGNORE:
            lat, lon, alt = msg.lat_int / 1e7, msg.lon_int / 1e7, msg.alt
            if not _finite(alt) or not (-90 <= lat <= 90 and -180 <= lon <= 180) or abs(alt) > 1e5:
                return self._bad_setpoint()
            if msg.coordinate_frame in frames_rel:
                home = self._home_ned or self._pos()
                alt = self.origin.alt_m - home[2] + alt
            n, e, d = geodetic_to_ned(lat, lon, alt, self.origin)
            pos = (float(n), float(e), float(d))
        if not mask & VEL_IGNORE:
            if not _finite(msg.vx, msg.vy, msg.vz) or max(abs(msg.vx), abs(msg.vy), abs(msg.vz)) > 1000.0:
                return self._bad_setpoint()
            vel = (msg.vx, msg.vy, msg.vz)
        if not mask & YAW_IGNORE and _finite(msg.yaw):
            self._yaw_rad = msg.yaw
        self._accept_setpoint(pos, vel, src)

    def _bad_setpoint(self) -> None:
        self.counters["bad_setpoint"] += 1
        if not self.px4:
            self._guided_stop()  # ArduPilot: invalid input stops the vehicle

    def _guided_stop(self) -> None:
        if not self.landed:
            self._set_guided_target("pos", (0.0, 0.0, 0.0), self._stopping_point())

    def _accept_setpoint(self, pos: tuple[float, float, float] | None, vel: tuple[float, float, float] | None, src: tuple[int, int]) -> None:
        if pos is None and vel is None:
            self.counters["ignored_setpoint"] += 1  # acceleration-only targets are not emulated
            if not self.px4:
                self._guided_stop()
            return
        kind = "posvel" if pos is not None and vel is not None else ("pos" if pos is not None else "vel")
        self._sp_times.append(self._now)
        if self.px4:
            self._pending_sp = (kind, vel or (0.0, 0.0, 0.0), pos)
            if self.behaviour != "offboard":
                return
            if self.landed and self.armed and (kind == "vel" and vel[2] < -0.2 or pos is not None and pos[2] < self._pos()[2] - 0.5):
                self.landed = False  # PX4 takes off in offboard when the setpoint asks to climb
                self._took_off = True
                self._landed_since_s = None
                self._event("takeoff", alt_m=None)
        elif self.landed:
            self._sp_time_s = self._now
            return  # ArduPilot: is_disarmed_or_landed() -> ground handling only
        self._controller = src
        self._set_guided_target(kind, vel or (0.0, 0.0, 0.0), pos)

    def _set_guided_target(self, kind: str, vel: tuple[float, float, float], pos: tuple[float, float, float] | None) -> None:
        self._sp_kind = kind
        self._sp_vel = vel
        self._sp_pos = pos
        self._sp_time_s = self._now
        self._guided_timed_out = False
        self._takeoff_down = None

    def _apply_offboard_pending(self) -> None:
        pending = self._pending_sp
        if pending is not None:
            kind, vel, pos = pending
            self._set_guided_target(kind, vel, pos)
            self._sp_time_s = self._sp_times[-1] if self._sp_times else self._now
        else:
            self._sp_kind = "pos" if not self.landed else "none"
            self._sp_pos = self._stopping_point()

    def _offboard_signal(self) -> bool:
        """PX4 offboardCheck.cpp: a setpoint received within the last COM_OF_LOSS_T seconds.

        (PX4's docs ask for a stream of at least 2 Hz; the check itself is this recency test,
        which a 2 Hz stream keeps passing with the default COM_OF_LOSS_T of 1 s.)
        """
        if not self._sp_times:
            return False
        return self._now - self._sp_times[-1] < self._p("COM_OF_LOSS_T")

    # -- parameters --
    def _param_value(self, name: str) -> Any:
        return mavlink.MAVLink_param_value_message(
            name.encode(), self.params.wire_value(name), self.params.type_of(name),
            len(self.params.names), self.params.index_of(name),
        )

    def _on_param_request_list(self, msg: Any, link_id: int, src: tuple[int, int]) -> None:
        for name in self.params.names:
            self._send(self._param_value(name), link_id)

    def _on_param_request_read(self, msg: Any, link_id: int, src: tuple[int, int]) -> None:
        name = msg.param_id
        if msg.param_index >= 0:
            if msg.param_index < len(self.params.names):
                self._send(self._param_value(self.params.names[msg.param_index]), link_id)
            else:
                self.counters["unknown_param"] += 1
            return
        if name in self.params:
            self._send(self._param_value(name), link_id)
        else:
            self.counters["unknown_param"] += 1

    def _on_param_set(self, msg: Any, link_id: int, src: tuple[int, int]) -> None:
        name = msg.param_id
        if name not in self.params:
            self.counters["unknown_param"] += 1
            return
        value = self.params.from_wire(name, msg.param_value, msg.param_type)
        if not _finite(value):
            self.counters["unknown_param"] += 1
            return
        self.set_param(name, value)
        self._send(self._param_value(name))  # ArduPilot broadcasts the new value on every link

    def set_param(self, name: str, value: float) -> None:
        """Set a parameter (KeyError if unknown) and apply its effect."""
        self.params.set(name, value)
        self._apply_limits()

    # -- streams --
    def _on_request_data_stream(self, msg: Any, link_id: int, src: tuple[int, int]) -> None:
        if self.px4:
            self.counters["ignored_message"] += 1
            return
        ids: tuple[int, ...]
        if msg.req_stream_id == mavlink.MAV_DATA_STREAM_ALL:
            ids = tuple(i for group in DATA_STREAM_GROUPS.values() for i in group)
        else:
            ids = DATA_STREAM_GROUPS.get(msg.req_stream_id, ())
        for msg_id in ids:
            if msg.start_stop == 0 or msg.req_message_rate == 0:
                self._intervals.pop(msg_id, None)
            else:
                self._intervals[msg_id] = 1.0 / min(max(msg.req_message_rate, 1), 50)
                self._next_due[msg_id] = self._now

    def _on_set_mode(self, msg: Any, link_id: int, src: tuple[int, int]) -> None:
        if msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            result = self.set_mode(msg.custom_mode, src)
        else:
            result = UNSUPPORTED
        self._ack(mavlink.MAVLINK_MSG_ID_SET_MODE, result, link_id, src)

    # ------------------------------------------------------------------ tick
    def tick(self, now_s: float) -> list[tuple[int | None, Any]]:
        """Advance to now_s (s): physics, modes, failsafes, streams. Returns and clears the outbox."""
        if self.dead:
            self.body.fleet.advance_to(now_s)
            self.outbox.clear()
            return []
        self._now = now_s
        t = self._t()
        if self.faults is not None and self.faults.die_at_s is not None and t >= self.faults.die_at_s:
            self._die()
            return []
        self.body.fleet.advance_to(now_s)
        dt = 0.0 if self._last_tick_s is None else max(0.0, now_s - self._last_tick_s)
        self._last_tick_s = now_s
        if not self._gps_fix and t >= self._p("MOCK_GPS_FIX_S"):
            self._gps_fix = True
            self._ekf_origin_ned = self._pos()
            self._home_ned = self._pos()
            self.statustext(SEVERITY_INFO, "EKF3 IMU0 is using GPS" if not self.px4 else "GPS fix acquired")
        if self.faults is not None:
            self._fault_events(t)
        self._update_landing()
        self._control(dt)
        self._battery(dt)
        if self.armed:
            self._fence()
            self._gcs_failsafe()
            self._auto_disarm()
        self._streams()
        out = self.outbox
        self.outbox = []
        return out

    def _fault_events(self, t: float) -> None:
        """Log the start and end of each injected fault window as events."""
        f = self.faults
        active = {
            "gps_loss": f.gps_lost(t),
            "gps_glitch": f.gps_offset_ne_m(t) != (0.0, 0.0),
            "sensor_dropout": f.sensor_dropped(t),
            "sensor_stuck": f.sensor_stuck_at(t) is not None,
            "link_outage": bool(f.outages) and any(a <= t < b for a, b in f.outages),
        }
        for kind, on in active.items():
            if on != self._faults_active.get(kind, False):
                self._faults_active[kind] = on
                self._event("fault_start" if on else "fault_end", kind=kind)

    def _die(self) -> None:
        self.dead = True
        self.armed = False
        self.body.set_motors(False)
        self._event("died")

    def _update_landing(self) -> None:
        if not self.armed:
            self.landed = True
            return
        on_ground = self.body.on_ground
        if self.landed:
            return
        if on_ground and self.body.velocity_ned_mps[2] >= -0.05 and self._descending_or_idle():
            if self._landed_since_s is None:
                self._landed_since_s = self._now
                return
            if self._now - self._landed_since_s >= 0.3:
                self.landed = True
                self._sp_kind = "none"
                self._takeoff_down = None
                self._event("land")
        else:
            self._landed_since_s = None

    def _descending_or_idle(self) -> bool:
        if self._takeoff_down is not None:
            return False
        return self.body.fleet.target_vel[self.body.i, 2] >= 0.0 or self.behaviour in ("land",) or self._rtl_phase == "land"

    def _climb_rate(self, target_down: float, rate_mps: float) -> float:
        err = target_down - self._pos()[2]
        fleet, i = self.body.fleet, self.body.i
        accel = float(fleet.accel_z[i])
        room = max(0.0, abs(err) - abs(float(fleet.vel[i, 2])) * float(fleet.tau[i]))
        speed = min(rate_mps, 1.5 * abs(err), math.sqrt(1.6 * accel * room))
        return math.copysign(speed, err)

    def _land_rate(self) -> float:
        height = self.body.ground_down_m - self._pos()[2]
        if self.px4:
            return self._p("MPC_LAND_SPEED") if height < self._p("MPC_LAND_ALT1") else self._p("MPC_Z_VEL_MAX_DN")
        if height < self._p("LAND_ALT_LOW") / 100.0:
            return self._p("LAND_SPEED") / 100.0
        return (self._p("LAND_SPEED_HIGH") or self._p("WPNAV_SPEED_DN")) / 100.0

    def _control(self, dt: float) -> None:
        body = self.body
        if not self.armed:
            body.set_motors(False)
            body.command((0.0, 0.0, 0.0))
            return
        body.set_motors(True)
        if self.landed:
            body.command((0.0, 0.0, 0.0))
            return
        if self._takeoff_down is not None:
            n, e, _ = self._hold_ned or self._pos()
            body.command((0.0, 0.0, self._climb_rate(self._takeoff_down, self._takeoff_rate)), (n, e, math.nan))
            if abs(self._pos()[2] - self._takeoff_down) < 0.15:
                self._hold_ned = (n, e, self._takeoff_down)
                self._takeoff_down = None
                if self.behaviour == "guided":
                    self._set_guided_target("pos", (0.0, 0.0, 0.0), self._hold_ned)
                if self.px4 and self.mode == PX4_TAKEOFF:
                    self._enter_mode(PX4_HOLD, "takeoff_complete")
                    self._hold_ned = (n, e, self._pos()[2])
            return
        behaviour = self.behaviour
        if behaviour in ("guided", "offboard"):
            self._guided(dt)
        elif behaviour == "land":
            n, e, _ = self._hold_ned or self._pos()
            body.command((0.0, 0.0, self._land_rate()), (n, e, math.nan))
        elif behaviour == "rtl":
            self._rtl()
        elif behaviour == "brake":
            if not self._brake_done:
                body.command((0.0, 0.0, 0.0))
                vn, ve, _ = body.velocity_ned_mps
                if math.hypot(vn, ve) < 0.2:
                    self._brake_done = True
                    self._hold_ned = self._pos()
            else:
                body.command((0.0, 0.0, 0.0), self._hold_ned)
        else:  # hold, hover, takeoff handled above
            if self._hold_ned is None:
                self._hold_ned = self._pos()
            body.command((0.0, 0.0, 0.0), self._hold_ned)

    def _guided(self, dt: float) -> None:
        body = self.body
        kind = self._sp_kind
        age = self._now - (self._sp_time_s if self._sp_time_s is not None else self._now)
        if self.behaviour == "offboard":
            if kind != "none" and age > self._p("COM_OF_LOSS_T") and not self._offboard_lost:
                self._offboard_lost = True
                self._offboard_failsafe()
                return
        elif kind in ("vel", "posvel") and age > self._p("GUID_TIMEOUT") and not self._guided_timed_out:
            # mode_guided.cpp: velocity targets older than GUID_TIMEOUT are zeroed -> brake to a hover
            self._guided_timed_out = True
            self._sp_vel = (0.0, 0.0, 0.0)
            self._event("guided_timeout", age_s=round(age, 3))
        if kind == "vel":
            body.command(self._sp_vel)
        elif kind == "posvel" and self._sp_pos is not None:
            vn, ve, vd = self._sp_vel
            n, e, d = self._sp_pos
            self._sp_pos = (n + vn * dt, e + ve * dt, d + vd * dt)
            body.command(self._sp_vel, self._sp_pos)
        elif kind == "pos" and self._sp_pos is not None:
            body.command((0.0, 0.0, 0.0), self._sp_pos)
        else:
            if self._hold_ned is None:
                self._hold_ned = self._pos()
            body.command((0.0, 0.0, 0.0), self._hold_ned)

    def _offboard_failsafe(self) -> None:
        action = int(self._p("COM_OBL_RC_ACT"))
        self.statustext(SEVERITY_CRITICAL, "Failsafe activated: no offboard signal")
        self._event("offboard_loss", action=action)
        # 0 Position, 1 Altitude, 2 Manual need RC, which the mock has none of: PX4 falls back to Hold
        target = {3: PX4_RTL, 4: PX4_LAND}.get(action, PX4_HOLD)
        if action == 6:
            self._die()
            return
        if action == 7:
            self.disarm(force=True, reason="offboard_loss")
            return
        self._enter_mode(target, "offboard_loss")

    def _rtl_begin(self) -> None:
        """RTL entry: climb to the return altitude over the stopping point, then go home."""
        home = self._home_ned or self._pos()
        n, e, d = self._hold_ned or self._pos()
        rtl_alt = self._p("RTL_RETURN_ALT") if self.px4 else self._p("RTL_ALT") / 100.0
        self._rtl_down = min(self._pos()[2], home[2] - rtl_alt) if rtl_alt > 0 else self._pos()[2]
        self._rtl_from = (n, e)
        self._rtl_phase = "climb"
        self._rtl_phase_s = self._now

    def _rtl(self) -> None:
        body = self.body
        home = self._home_ned or self._pos()
        n, e, d = self._pos()
        phase = self._rtl_phase
        if phase == "climb":
            fn, fe = self._rtl_from
            body.command((0.0, 0.0, self._climb_rate(self._rtl_down, float(body.fleet.climb[body.i]))), (fn, fe, math.nan))
            if abs(d - self._rtl_down) < 0.3:
                self._rtl_phase = "return" if math.hypot(n - home[0], e - home[1]) > 1.0 else "loiter"
                self._rtl_phase_s = self._now
        elif phase == "return":
            body.command((0.0, 0.0, 0.0), (home[0], home[1], self._rtl_down))
            if math.hypot(n - home[0], e - home[1]) < 1.0:
                self._rtl_phase = "loiter"
                self._rtl_phase_s = self._now
        elif phase == "loiter":
            if self.px4 and self._p("RTL_DESCEND_ALT") > 0 and self._rtl_down < home[2] - self._p("RTL_DESCEND_ALT"):
                self._rtl_down = home[2] - self._p("RTL_DESCEND_ALT")
            body.command((0.0, 0.0, self._climb_rate(self._rtl_down, float(body.fleet.descent[body.i]))), (home[0], home[1], math.nan))
            wait = self._p("RTL_LAND_DELAY") if self.px4 else self._p("RTL_LOIT_TIME") / 1000.0
            if (self.px4 and wait < 0) or abs(d - self._rtl_down) > 0.3:
                return
            if self._now - self._rtl_phase_s >= wait:
                final = 0.0 if self.px4 else self._p("RTL_ALT_FINAL") / 100.0
                self._rtl_phase = "final" if final > 0 else "land"
        elif phase == "final":
            final_down = home[2] - self._p("RTL_ALT_FINAL") / 100.0
            body.command((0.0, 0.0, self._climb_rate(final_down, float(body.fleet.descent[body.i]))), (home[0], home[1], math.nan))
        elif phase == "land":
            body.command((0.0, 0.0, self._land_rate()), (home[0], home[1], math.nan))

    # -- failsafes --
    def _battery(self, dt: float) -> None:
        flying = self.armed and not self.landed
        if not self.armed:
            current = 0.6
        elif self.landed:
            current = 3.0
        else:
            vn, ve, vd = self.body.velocity_ned_mps
            current = self._p("MOCK_HOVER_A") * (1.0 + 0.03 * math.hypot(vn, ve) + 0.1 * max(0.0, -vd))
        if self.faults is not None:
            current += self.faults.battery_extra_a
        self._current_a = current
        self._used_mah += current * dt / 3.6
        capacity = self._capacity_mah()
        frac = min(1.0, self._used_mah / capacity)
        cells = max(1, int(self._p("MOCK_BATT_CELLS")))
        self._voltage_v = cells * (4.2 - 0.9 * frac - 0.6 * max(0.0, frac - 0.9)) - 0.0015 * cells * current
        if not self.armed:
            return
        if self.px4:
            remaining = 1.0 - frac
            if not self._batt_low and remaining < self._p("BAT_LOW_THR"):
                self._battery_event("low", flying)
            if not self._batt_critical and remaining < self._p("BAT_CRIT_THR"):
                self._battery_event("critical", flying)
            if not self._batt_emergency and remaining < self._p("BAT_EMERGEN_THR"):
                self._battery_event("emergency", flying)
            return
        remaining_mah = capacity - self._used_mah
        timer = self._p("BATT_LOW_TIMER")
        low_v, crt_v = self._p("BATT_LOW_VOLT"), self._p("BATT_CRT_VOLT")
        crit_now = (crt_v > 0 and self._voltage_v < crt_v) or (self._p("BATT_CRT_MAH") > 0 and remaining_mah < self._p("BATT_CRT_MAH"))
        low_now = (low_v > 0 and self._voltage_v < low_v) or (self._p("BATT_LOW_MAH") > 0 and remaining_mah < self._p("BATT_LOW_MAH"))
        self._batt_crit_since = (self._batt_crit_since if self._batt_crit_since is not None else self._now) if crit_now else None
        self._batt_low_since = (self._batt_low_since if self._batt_low_since is not None else self._now) if low_now else None
        if not self._batt_critical and crit_now and self._now - self._batt_crit_since >= timer:
            self._battery_event("critical", flying)
        elif not self._batt_low and low_now and self._now - self._batt_low_since >= timer:
            self._battery_event("low", flying)

    def _capacity_mah(self) -> float:
        return max(1.0, self._p("BAT1_CAPACITY") if self.px4 else self._p("BATT_CAPACITY"))

    def _battery_event(self, level: str, flying: bool) -> None:
        if level == "low":
            self._batt_low = True
        elif level == "critical":
            self._batt_low = self._batt_critical = True
        else:
            self._batt_low = self._batt_critical = self._batt_emergency = True
        self.in_failsafe = True
        if self.px4:
            self.statustext(SEVERITY_CRITICAL if level != "low" else SEVERITY_WARNING, f"{'Low' if level == 'low' else level.capitalize()} battery level!")
            act = int(self._p("COM_LOW_BAT_ACT"))
            target = None
            if level == "critical" and act in (2, 3):
                target = PX4_LAND if act == 2 else PX4_RTL
            elif level == "emergency" and act in (2, 3):
                target = PX4_LAND
        else:
            self.statustext(SEVERITY_CRITICAL if level == "critical" else SEVERITY_WARNING,
                            f"Battery 1 is {level} {self._voltage_v:.2f}V used {self._used_mah:.0f} mAh")
            act = int(self._p("BATT_FS_CRT_ACT" if level == "critical" else "BATT_FS_LOW_ACT"))
            target = {1: AP_MODES["LAND"], 2: AP_MODES["RTL"], 3: AP_MODES["RTL"], 4: AP_MODES["RTL"], 6: AP_MODES["RTL"]}.get(act)
            if act == 5:
                self._event(f"battery_{level}", action=act, voltage_v=round(self._voltage_v, 3))
                self.disarm(force=True, reason="battery_terminate")
                return
        self._event(f"battery_{level if level != 'emergency' else 'critical'}", action=act, voltage_v=round(self._voltage_v, 3), level=level)
        if target is not None:
            self._failsafe_mode(target, f"battery_{level}", flying)

    def _failsafe_mode(self, target: int, reason: str, flying: bool) -> None:
        if not flying:
            if self.landed and self.armed:
                self.disarm(force=True, reason=reason)
            return
        land = PX4_LAND if self.px4 else AP_MODES["LAND"]
        if self.mode == land or self.mode == target:
            return
        if target != land and self.behaviour == "rtl":
            return
        if self._ap_mode_allowed(target) != ACCEPTED if not self.px4 else not self._position_ok():
            target = land
        self._enter_mode(target, reason)

    def _fence(self) -> None:
        if self.landed:
            return
        home = self._home_ned
        if home is None:
            return
        n, e, d = self._pos()
        dist = math.hypot(n - home[0], e - home[1])
        alt = home[2] - d
        breach = ""
        if self.px4:
            hor, ver = self._p("GF_MAX_HOR_DIST"), self._p("GF_MAX_VER_DIST")
            if hor > 0 and dist > hor:
                breach = "circle"
            elif ver > 0 and alt > ver:
                breach = "ceiling"
        elif self._p("FENCE_ENABLE"):
            ftype = int(self._p("FENCE_TYPE"))
            if ftype & 2 and dist > self._p("FENCE_RADIUS"):
                breach = "circle"
            elif ftype & 1 and alt > self._p("FENCE_ALT_MAX"):
                breach = "ceiling"
        if not breach:
            if self._fence_breached:
                self._fence_breached = False
                self._event("fence_clear")
            return
        if self._fence_breached:
            return
        self._fence_breached = True
        if self.px4:
            act = int(self._p("GF_ACTION"))
            self.statustext(SEVERITY_CRITICAL, "Geofence violated")
            self._event("fence_breach", kind=breach, distance_m=round(dist, 2), alt_m=round(alt, 2), action=act)
            if act == 4:
                self._die()
                return
            target = {2: PX4_HOLD, 3: PX4_RTL, 5: PX4_LAND}.get(act)
        else:
            act = int(self._p("FENCE_ACTION"))
            self.statustext(SEVERITY_CRITICAL, f"Fence Breached: {'Circle' if breach == 'circle' else 'Max Alt'}")
            self._event("fence_breach", kind=breach, distance_m=round(dist, 2), alt_m=round(alt, 2), action=act)
            target = {1: AP_MODES["RTL"], 2: AP_MODES["LAND"], 3: AP_MODES["RTL"], 4: AP_MODES["BRAKE"], 5: AP_MODES["RTL"]}.get(act)
        if target is not None and self.behaviour not in ("land", "rtl"):
            self._failsafe_mode(target, "fence_breach", True)

    def _gcs_failsafe(self) -> None:
        if self.px4:
            action, timeout = int(self._p("NAV_DLL_ACT")), self._p("COM_DL_LOSS_T")
        else:
            action, timeout = int(self._p("FS_GCS_ENABLE")), self._p("FS_GCS_TIMEOUT")
        if action == 0 or self.landed:
            return
        watched = [t for (sysid, comp), t in self._peer_heartbeat_s.items()
                   if (not self.px4 and sysid == self._p("SYSID_MYGCS")) or (sysid, comp) == self._controller]
        if not watched:
            return  # never heard the controlling peer: nothing to lose
        age = self._now - max(watched)
        if age <= timeout:
            if self._gcs_lost:
                self._gcs_lost = False
                self.in_failsafe = self._batt_low
                self._event("gcs_heartbeat_regained")
            return
        if self._gcs_lost:
            return
        self._gcs_lost = True
        self.in_failsafe = True
        self.statustext(SEVERITY_CRITICAL, "GCS Failsafe" if not self.px4 else "Failsafe activated: no connection to ground station")
        self._event("gcs_heartbeat_lost", age_s=round(age, 3), action=action)
        if self.px4:
            if action == 5:
                self._die()
                return
            if action == 6:
                self.disarm(force=True, reason="gcs_heartbeat_lost")
                return
            target = {1: PX4_HOLD, 2: PX4_RTL, 3: PX4_LAND}.get(action)
        else:
            target = {1: AP_MODES["RTL"], 2: AP_MODES["RTL"], 3: AP_MODES["RTL"], 4: AP_MODES["RTL"], 5: AP_MODES["LAND"], 6: AP_MODES["RTL"]}.get(action)
        if target is not None:
            self._failsafe_mode(target, "gcs_heartbeat_lost", True)

    def _auto_disarm(self) -> None:
        if not self.landed:
            return
        since = self._landed_since_s if self._landed_since_s is not None else self._arm_time_s
        if self.px4:
            delay = self._p("COM_DISARM_LAND") if self._took_off else self._p("COM_DISARM_PRFLT")
            if delay > 0 and self._now - since >= delay:
                self.disarm(reason="auto_disarm")
            return
        if self.behaviour == "land" or self._rtl_phase == "land":
            self.disarm(reason="landed")  # mode_land.cpp: disarm on touchdown
            return
        delay = self._p("DISARM_DELAY")
        if delay > 0 and self._now - since >= delay:
            self.disarm(reason="auto_disarm")

    # -- faults/signing hooks for the server --
    def report_rejected_signature(self) -> None:
        """Tell the operator once that unsigned or badly signed packets are being dropped."""
        self.statustext_once("signing", SEVERITY_WARNING, "Rejecting unsigned or badly signed MAVLink")

    # ------------------------------------------------------------------ output
    def _streams(self) -> None:
        now = self._now
        due = self._next_due
        for msg_id, interval in self._intervals.items():
            t = due.get(msg_id)
            if t is None:
                due[msg_id] = now + interval
                continue
            if now + 1e-9 >= t:
                nxt = t + interval
                due[msg_id] = nxt if nxt > now else now + interval
                msg = self._BUILDERS[msg_id](self)
                if msg is not None:
                    self.outbox.append((None, msg))

    def reported_ned(self) -> tuple[float, float, float]:
        """Position the GPS/EKF reports (truth + noise + glitch), NED m from the origin."""
        n, e, d = self._pos()
        en, ee, ed = self.body.gps_error_ned_m
        if self.faults is not None:
            gn, ge = self.faults.gps_offset_ne_m(self._t())
            n, e = n + gn, e + ge
        return n + en, e + ee, d + ed

    def _geodetic(self) -> tuple[float, float, float]:
        t = self.body.fleet.time_s
        if t != self._geo_cache_t:
            self._geo_cache = self._to_geodetic(*self.reported_ned())
            self._geo_cache_t = t
        return self._geo_cache

    def base_mode(self) -> int:
        """HEARTBEAT.base_mode for the current state."""
        flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.px4:
            behaviour = self.behaviour
            if behaviour in ("offboard", "takeoff", "hold", "rtl", "land") or self.mode == PX4_MISSION:
                flags |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
            else:
                flags |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        else:
            flags |= mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
            # GCS_MAVLINK_Copter::base_mode: GUIDED_ENABLED while the horizontal position controller runs
            if self.armed and not self.landed and self.behaviour in ("guided", "hold", "rtl", "land", "brake"):
                flags |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            flags |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        return flags

    def system_status(self) -> int:
        """HEARTBEAT.system_status: CRITICAL in a failsafe, STANDBY landed, ACTIVE flying."""
        if self.in_failsafe and self.armed:
            return mavlink.MAV_STATE_CRITICAL
        if self.px4:
            return mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
        return mavlink.MAV_STATE_STANDBY if self.landed else mavlink.MAV_STATE_ACTIVE

    def _msg_heartbeat(self) -> Any:
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR,
            mavlink.MAV_AUTOPILOT_PX4 if self.px4 else mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
            self.base_mode(), self.mode, self.system_status(), 3,
        )

    def _msg_sys_status(self) -> Any:
        health = SENSORS
        if not self._position_ok():
            health &= ~mavlink.MAV_SYS_STATUS_SENSOR_GPS
        if self._arm_checks() is not None and not self.armed:
            health &= ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
        remaining = max(0, min(100, round(100.0 * (1.0 - self._used_mah / self._capacity_mah()))))
        return mavlink.MAVLink_sys_status_message(
            SENSORS, SENSORS, health, 150, int(self._voltage_v * 1000), int(self._current_a * 100), remaining,
            0, 0, 0, 0, 0, 0, 0, 0, 0,
        )

    def _msg_system_time(self) -> Any:
        return mavlink.MAVLink_system_time_message(int(time.time() * 1e6), self._boot_ms())

    def _gps_ok_now(self) -> bool:
        return self._position_ok()

    def _msg_gps_raw_int(self) -> Any:
        lat, lon, alt = self._geodetic()
        vn, ve, vd = self.body.velocity_ned_mps
        speed = math.hypot(vn, ve)
        if self._gps_ok_now():
            fix, sats = mavlink.GPS_FIX_TYPE_3D_FIX, 12
        else:
            fix, sats = mavlink.GPS_FIX_TYPE_NO_FIX, 0
            lat = lon = 0.0
            alt = 0.0
        cog = int(math.degrees(math.atan2(ve, vn)) % 360 * 100) if speed > 0.2 else 65535
        return mavlink.MAVLink_gps_raw_int_message(
            int(self._t() * 1e6), fix, int(lat * 1e7), int(lon * 1e7), int(alt * 1000), 121 if sats else 65535,
            200 if sats else 65535, int(speed * 100), cog, sats, 0, 300, 500, 150, 0, 0,
        )

    def _msg_global_position_int(self) -> Any:
        if not self._position_ok():
            return None
        lat, lon, alt = self._geodetic()
        home = self._home_ned or self._pos()
        rel = home[2] - self.reported_ned()[2]
        vn, ve, vd = self.body.velocity_ned_mps
        return mavlink.MAVLink_global_position_int_message(
            self._boot_ms(), int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)), int(round(rel * 1000)),
            int(vn * 100), int(ve * 100), int(vd * 100), int(math.degrees(self._yaw_rad) % 360 * 100),
        )

    def _msg_local_position_ned(self) -> Any:
        if not self._position_ok() or self._ekf_origin_ned is None:
            return None
        n, e, d = self.reported_ned()
        o = self._ekf_origin_ned
        vn, ve, vd = self.body.velocity_ned_mps
        return mavlink.MAVLink_local_position_ned_message(self._boot_ms(), n - o[0], e - o[1], d - o[2], vn, ve, vd)

    def _msg_attitude(self) -> Any:
        an, ae, _ = self.body.accel_ned_mps2 if self.armed and not self.landed else (0.0, 0.0, 0.0)
        c, s = math.cos(self._yaw_rad), math.sin(self._yaw_rad)
        forward, right = an * c + ae * s, -an * s + ae * c
        pitch = -math.atan2(forward, 9.80665)
        roll = math.atan2(right, 9.80665)
        return mavlink.MAVLink_attitude_message(self._boot_ms(), roll, pitch, self._wrap(self._yaw_rad), 0.0, 0.0, 0.0)

    @staticmethod
    def _wrap(a: float) -> float:
        return (a + math.pi) % (2 * math.pi) - math.pi

    def _msg_vfr_hud(self) -> Any:
        vn, ve, vd = self.body.velocity_ned_mps
        speed = math.hypot(vn, ve)
        _, _, alt = self._geodetic()
        throttle = 0 if not self.armed else (10 if self.landed else 45)
        return mavlink.MAVLink_vfr_hud_message(speed, speed, int(math.degrees(self._yaw_rad) % 360), throttle, alt, -vd)

    def _msg_battery_status(self) -> Any:
        remaining = max(0, min(100, round(100.0 * (1.0 - self._used_mah / self._capacity_mah()))))
        voltages = [min(65534, int(self._voltage_v * 1000))] + [65535] * 9
        state = mavlink.MAV_BATTERY_CHARGE_STATE_OK
        if self._batt_critical:
            state = mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL
        elif self._batt_low:
            state = mavlink.MAV_BATTERY_CHARGE_STATE_LOW
        return mavlink.MAVLink_battery_status_message(
            0, mavlink.MAV_BATTERY_FUNCTION_UNKNOWN, mavlink.MAV_BATTERY_TYPE_LIPO, 32767, voltages,
            int(self._current_a * 100), int(self._used_mah), -1, remaining, 0, state, [0, 0, 0, 0], 0, 0,
        )

    def landed_state(self) -> int:
        """EXTENDED_SYS_STATE.landed_state."""
        if self.landed:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self._takeoff_down is not None:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if self.behaviour == "land" or self._rtl_phase == "land":
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

    def _msg_extended_sys_state(self) -> Any:
        return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED, self.landed_state())

    def _msg_home_position(self) -> Any:
        if self._home_ned is None:
            return None
        hn, he, hd = self._home_ned
        lat, lon, alt = self._to_geodetic(hn, he, hd)
        o = self._ekf_origin_ned or self._home_ned
        return mavlink.MAVLink_home_position_message(
            int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7)), int(round(float(alt) * 1000)),
            hn - o[0], he - o[1], hd - o[2], [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(self._t() * 1e6),
        )

    def _msg_autopilot_version(self) -> Any:
        caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT | mavlink.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION)
        if self.px4:
            caps |= mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            version = (1 << 24) | (14 << 16) | (3 << 8) | 255
        else:
            caps |= mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST | mavlink.MAV_PROTOCOL_CAPABILITY_COMPASS_CALIBRATION
            version = (4 << 24) | (5 << 16) | (7 << 8) | 255
        return mavlink.MAVLink_autopilot_version_message(
            caps, version, 0, 0, 0, [0x6d, 0x6f, 0x63, 0x6b, 0, 0, 0, 0], [0] * 8, [0] * 8,
            0x1209 if not self.px4 else 0x26AC, 0x5741 if not self.px4 else 0x0011, 0x4D4F434B0000 + self.sysid, [0] * 18,
        )

    def sensor_value(self) -> float | None:
        """The sensor reading at the true position now (None without a field)."""
        if self.field is None:
            return None
        n, e, _ = self._pos()
        return float(self.field(n, e))

    def _msg_named_value_float(self) -> Any:
        if self.field is None:
            return None
        t = self._t()
        if self.faults is not None:
            if self.faults.sensor_dropped(t):
                return None
            stuck = self.faults.sensor_stuck_at(t)
            if stuck is not None:
                if self._sensor_stuck_window != stuck:
                    self._sensor_stuck_window = stuck
                    self._sensor_stuck_value = self.sensor_value()
                return mavlink.MAVLink_named_value_float_message(self._boot_ms(), self.sensor_name, self._sensor_stuck_value)
        value = self.sensor_value()
        return mavlink.MAVLink_named_value_float_message(self._boot_ms(), self.sensor_name, value)

    _HANDLERS: dict[str, Callable[..., None]] = {
        "HEARTBEAT": _on_heartbeat,
        "TIMESYNC": _on_timesync,
        "COMMAND_LONG": _on_command_long,
        "COMMAND_INT": _on_command_int,
        "SET_MODE": _on_set_mode,
        "SET_POSITION_TARGET_LOCAL_NED": _on_set_position_target_local_ned,
        "SET_POSITION_TARGET_GLOBAL_INT": _on_set_position_target_global_int,
        "PARAM_REQUEST_LIST": _on_param_request_list,
        "PARAM_REQUEST_READ": _on_param_request_read,
        "PARAM_SET": _on_param_set,
        "REQUEST_DATA_STREAM": _on_request_data_stream,
    }
    _COMMANDS: dict[int, Callable[..., int | None]] = {
        mavlink.MAV_CMD_DO_SET_MODE: _cmd_set_mode,
        mavlink.MAV_CMD_COMPONENT_ARM_DISARM: _cmd_arm,
        mavlink.MAV_CMD_NAV_TAKEOFF: _cmd_takeoff,
        mavlink.MAV_CMD_NAV_LAND: _cmd_land,
        mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: _cmd_rtl,
        mavlink.MAV_CMD_NAV_LOITER_UNLIM: _cmd_loiter,
        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: _cmd_set_message_interval,
        mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: _cmd_get_message_interval,
        mavlink.MAV_CMD_REQUEST_MESSAGE: _cmd_request_message,
        mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _cmd_request_capabilities,
        mavlink.MAV_CMD_DO_CHANGE_SPEED: _cmd_change_speed,
        mavlink.MAV_CMD_DO_REPOSITION: _cmd_reposition,
    }
    _BUILDERS: dict[int, Callable[..., Any]] = {
        HEARTBEAT: _msg_heartbeat,
        SYS_STATUS: _msg_sys_status,
        SYSTEM_TIME: _msg_system_time,
        GPS_RAW_INT: _msg_gps_raw_int,
        ATTITUDE: _msg_attitude,
        LOCAL_POSITION_NED: _msg_local_position_ned,
        GLOBAL_POSITION_INT: _msg_global_position_int,
        VFR_HUD: _msg_vfr_hud,
        BATTERY_STATUS: _msg_battery_status,
        AUTOPILOT_VERSION: _msg_autopilot_version,
        HOME_POSITION: _msg_home_position,
        EXTENDED_SYS_STATE: _msg_extended_sys_state,
        NAMED_VALUE_FLOAT: _msg_named_value_float,
    }
