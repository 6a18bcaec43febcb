"""Telemetry: the message builders and the per-link emission of HEARTBEAT and streams.

What each message says comes from the estimator, not from the truth: GLOBAL_POSITION_INT
has lat = lon = 0 before the EKF origin and frozen values while the GPS is lost
(GCS_Common.cpp send_global_position_int: "we send stale data"); LOCAL_POSITION_NED is
sent only with an origin (AP_AHRS::get_relative_position_NED_origin); GPS_RAW_INT has
the fix, satellites and HDOP of the estimator's GPS; HOME_POSITION only once home is
set. A builder returning None means the message cannot be sent now.

REQUEST_DATA_STREAM groups are ArduCopter's (GCS_MAVLink_Copter.cpp STREAM_*_msgs),
restricted to the messages emulated here.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

if TYPE_CHECKING:
    from mock_vehicle.autopilot import Autopilot

HEARTBEAT, SYS_STATUS, SYSTEM_TIME, GPS_RAW_INT, ATTITUDE = 0, 1, 2, 24, 30
LOCAL_POSITION_NED, GLOBAL_POSITION_INT, VFR_HUD, BATTERY_STATUS, AUTOPILOT_VERSION = 32, 33, 74, 147, 148
EKF_STATUS_REPORT, ESTIMATOR_STATUS, HOME_POSITION, EXTENDED_SYS_STATE, NAMED_VALUE_FLOAT = 193, 230, 242, 245, 251

DATA_STREAM_GROUPS = {
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: (SYS_STATUS, GPS_RAW_INT),
    mavlink.MAV_DATA_STREAM_POSITION: (GLOBAL_POSITION_INT, LOCAL_POSITION_NED),
    mavlink.MAV_DATA_STREAM_EXTRA1: (ATTITUDE,),
    mavlink.MAV_DATA_STREAM_EXTRA2: (VFR_HUD,),
    mavlink.MAV_DATA_STREAM_EXTRA3: (SYSTEM_TIME, BATTERY_STATUS, EKF_STATUS_REPORT),
}


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _hdg_cdeg(yaw: float) -> int:
    return int(math.degrees(yaw) % 360 * 100) % 36000


def heartbeat(ap: Autopilot) -> Any:
    return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, ap.flavour.autopilot_type,
                                             ap.flavour.base_mode(ap), ap.mode, ap.flavour.system_status(ap), 3)


def sys_status(ap: Autopilot) -> Any:
    present, enabled, health = ap.flavour.sys_status_bits(ap)
    capacity = ap.flavour.capacity_mah(ap)
    return mavlink.MAVLink_sys_status_message(
        present, enabled, health, 150, int(ap.battery.voltage_v * 1000), int(ap.battery.current_a * 100),
        ap.battery.remaining_pct(capacity), 0, 0, 0, 0, 0, 0, 0, 0, 0)


def system_time(ap: Autopilot) -> Any:
    """time_unix_usec from the injected clock once GPS time is known (0 before, as ArduPilot)."""
    unix_us = 0
    if ap.unix_time_offset_s is not None and ap.estimator.gps_present:
        unix_us = int((ap.now_s + ap.unix_time_offset_s) * 1e6)
    return mavlink.MAVLink_system_time_message(unix_us, ap.boot_ms())


def gps_raw_int(ap: Autopilot) -> Any:
    fix, sats, hdop, vdop = ap.estimator.gps_quality()
    vn, ve, _ = ap.body.velocity_ned_mps
    if fix >= 3:
        lat, lon, alt = ap.to_geodetic(*ap.gps_ned())
        speed = math.hypot(vn, ve)
    else:
        lat = lon = alt = speed = 0.0
    cog = int(math.degrees(math.atan2(ve, vn)) % 360 * 100) if speed > 0.2 else 65535
    h_acc = int(hdop * 10) if fix >= 3 else 0
    return mavlink.MAVLink_gps_raw_int_message(
        int(ap.t_boot_s * 1e6), fix, int(lat * 1e7), int(lon * 1e7), int(alt * 1000), hdop, vdop, int(speed * 100),
        cog, sats, 0, h_acc, int(vdop * 10) if fix >= 3 else 0, 150 if fix >= 3 else 0, 0, 0)


def _estimated_velocity(ap: Autopilot) -> tuple[float, float, float]:
    vn, ve, vd = ap.body.velocity_ned_mps
    if not ap.estimator.position_known:
        return 0.0, 0.0, vd  # constant position mode: horizontal velocity is held at zero
    return vn, ve, vd


def global_position_int(ap: Autopilot) -> Any:
    if not ap.flavour.global_position_available(ap):
        return None
    vn, ve, vd = _estimated_velocity(ap)
    hdg = _hdg_cdeg(ap.control.yaw_rad)
    if not ap.estimator.origin_set:
        height = ap.body.ground_down_m - ap.body.position_ned_m[2]
        return mavlink.MAVLink_global_position_int_message(
            ap.boot_ms(), 0, 0, int(round(height * 1000)) - 20, 0, int(vn * 100), int(ve * 100), int(vd * 100), hdg)
    lat, lon, alt = ap.geodetic()
    home = ap.home_ned or ap.reported_ned()
    rel = home[2] - ap.reported_ned()[2]
    return mavlink.MAVLink_global_position_int_message(
        ap.boot_ms(), int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)), int(round(rel * 1000)),
        int(vn * 100), int(ve * 100), int(vd * 100), hdg)


def local_position_ned(ap: Autopilot) -> Any:
    o = ap.ekf_origin_ned
    if o is None:
        return None
    n, e, d = ap.reported_ned()
    vn, ve, vd = _estimated_velocity(ap)
    return mavlink.MAVLink_local_position_ned_message(ap.boot_ms(), n - o[0], e - o[1], d - o[2], vn, ve, vd)


def attitude(ap: Autopilot) -> Any:
    an, ae, _ = ap.body.accel_ned_mps2 if ap.armed and not ap.landed else (0.0, 0.0, 0.0)
    yaw = ap.control.yaw_rad
    c, s = math.cos(yaw), math.sin(yaw)
    forward, right = an * c + ae * s, -an * s + ae * c
    return mavlink.MAVLink_attitude_message(ap.boot_ms(), math.atan2(right, 9.80665), -math.atan2(forward, 9.80665),
                                            _wrap(yaw), 0.0, 0.0, 0.0)


def vfr_hud(ap: Autopilot) -> Any:
    vn, ve, vd = ap.body.velocity_ned_mps
    speed = math.hypot(vn, ve)
    alt = ap.geodetic()[2] if ap.estimator.origin_set else ap.body.ground_down_m - ap.body.position_ned_m[2]
    throttle = 0 if not ap.armed else (10 if ap.landed else 45)
    return mavlink.MAVLink_vfr_hud_message(speed, speed, int(math.degrees(ap.control.yaw_rad) % 360), throttle, alt, -vd)


def battery_status(ap: Autopilot) -> Any:
    b = ap.battery
    level = ap.battery_levels.level
    state = {"low": mavlink.MAV_BATTERY_CHARGE_STATE_LOW, "critical": mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL,
             "emergency": mavlink.MAV_BATTERY_CHARGE_STATE_EMERGENCY}.get(level, mavlink.MAV_BATTERY_CHARGE_STATE_OK)
    voltages = [min(65534, int(b.voltage_v * 1000))] + [65535] * 9
    return mavlink.MAVLink_battery_status_message(
        0, mavlink.MAV_BATTERY_FUNCTION_UNKNOWN, mavlink.MAV_BATTERY_TYPE_LIPO, 32767, voltages, int(b.current_a * 100),
        int(b.used_mah), -1, b.remaining_pct(ap.flavour.capacity_mah(ap)), 0, state, [0, 0, 0, 0], 0, 0)


def home_position(ap: Autopilot) -> Any:
    if ap.home_ned is None:
        return None
    hn, he, hd = ap.home_ned
    lat, lon, alt = ap.to_geodetic(hn, he, hd)
    o = ap.ekf_origin_ned or ap.home_ned
    return mavlink.MAVLink_home_position_message(
        int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)), hn - o[0], he - o[1], hd - o[2],
        [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(ap.t_boot_s * 1e6))


def extended_sys_state(ap: Autopilot) -> Any:
    return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED, ap.landed_state())


def named_value_float(ap: Autopilot) -> Any:
    """The sensor at the true position; faults: dropout (not sent), stuck (frozen), NaN."""
    if ap.field is None:
        return None
    f, t = ap.faults, ap.t_faults_s()
    value = None
    if f is not None:
        if f.sensor_dropped(t):
            return None
        if f.sensor_nan(t):
            value = math.nan
        else:
            stuck = f.sensor_stuck_at(t)
            if stuck is not None:
                if ap._sensor_stuck is None or ap._sensor_stuck[0] != stuck:
                    ap._sensor_stuck = (stuck, ap.sensor_value())
                value = ap._sensor_stuck[1]
    if value is None:
        value = ap.sensor_value()
    return mavlink.MAVLink_named_value_float_message(ap.boot_ms(), ap.sensor_name, value)


BUILDERS: dict[int, Callable[[Any], Any]] = {
    HEARTBEAT: heartbeat, SYS_STATUS: sys_status, SYSTEM_TIME: system_time, GPS_RAW_INT: gps_raw_int,
    ATTITUDE: attitude, LOCAL_POSITION_NED: local_position_ned, GLOBAL_POSITION_INT: global_position_int,
    VFR_HUD: vfr_hud, BATTERY_STATUS: battery_status, HOME_POSITION: home_position,
    EXTENDED_SYS_STATE: extended_sys_state, NAMED_VALUE_FLOAT: named_value_float,
    AUTOPILOT_VERSION: lambda ap: ap.flavour.autopilot_version(ap),
    EKF_STATUS_REPORT: lambda ap: ap.flavour.estimator_status(ap) if ap.flavour.estimator_msg_id == EKF_STATUS_REPORT else None,
    ESTIMATOR_STATUS: lambda ap: ap.flavour.estimator_status(ap) if ap.flavour.estimator_msg_id == ESTIMATOR_STATUS else None,
}
STREAMABLE = frozenset(BUILDERS) - {HEARTBEAT, AUTOPILOT_VERSION}


def build(ap: Autopilot, msg_id: int) -> Any:
    """The message now (None if it cannot be sent now)."""
    return BUILDERS[msg_id](ap)


def emit(ap: Autopilot) -> None:
    """HEARTBEAT at 1 Hz on every link, then whatever each link's streams have due."""
    now = ap.now_s
    if now + 1e-9 >= ap._next_heartbeat_s:
        nxt = ap._next_heartbeat_s + 1.0
        ap._next_heartbeat_s = nxt if nxt > now else now + 1.0
        ap.outbox.append((None, heartbeat(ap)))
    due = ap.streams.due(now)
    if not due:
        return
    built: dict[int, Any] = {}
    for link_id, msg_id in due:
        msg = built.get(msg_id, False)
        if msg is False:
            msg = built[msg_id] = BUILDERS[msg_id](ap)
        if msg is not None:
            ap.outbox.append((link_id, msg))


def request_data_stream(ap: Autopilot, msg: Any, link_id: int) -> None:
    """REQUEST_DATA_STREAM on this link (ArduPilot handle_request_data_stream: rate capped at 50 Hz)."""
    if msg.req_stream_id == mavlink.MAV_DATA_STREAM_ALL:
        ids: tuple[int, ...] = tuple(i for group in DATA_STREAM_GROUPS.values() for i in group)
    else:
        ids = DATA_STREAM_GROUPS.get(msg.req_stream_id, ())
    rate = 0 if msg.start_stop == 0 else min(msg.req_message_rate, 50)
    for msg_id in ids:
        ap.streams.set_interval(link_id, msg_id, 1.0 / rate if rate > 0 else None, ap.now_s)
