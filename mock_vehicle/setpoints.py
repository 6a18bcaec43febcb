"""Decoding of SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT into targets in the origin's NED frame.

Frames, masks and sanity limits as ArduCopter GCS_MAVLink_Copter.cpp
(handle_message_set_position_target_*): LOCAL_NED is relative to the EKF origin,
LOCAL_OFFSET_NED / BODY_OFFSET_NED to the vehicle, BODY frames rotated by yaw; force
setpoints and acceleration-only targets are not flown; NaN or |v| >= 1000 m/s velocity
(sane_vel_or_acc_vector) and absurd positions are rejected.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from shiner_uav.core.geodesy import GeoPoint, geodetic_to_ned

POS_IGNORE = 0b111
VEL_IGNORE = 0b111 << 3
ACC_IGNORE = 0b111 << 6
FORCE_SET = 1 << 9
YAW_IGNORE = 1 << 10
YAW_RATE_IGNORE = 1 << 11

BODY_FRAMES = (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED)
LOCAL_FRAMES_ARDUPILOT = (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_OFFSET_NED, *BODY_FRAMES)
LOCAL_FRAMES_PX4 = (mavlink.MAV_FRAME_LOCAL_NED, *BODY_FRAMES)
GLOBAL_RELATIVE_FRAMES = (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                          mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)
GLOBAL_FRAMES = GLOBAL_RELATIVE_FRAMES + (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT)
MAX_VELOCITY_MPS = 1000.0
MAX_OFFSET_M = 1e6

Vec3 = tuple[float, float, float]


class Target(NamedTuple):
    """A decoded setpoint: position and/or velocity (None: not given), yaw (None: keep)."""

    pos: Vec3 | None
    vel: Vec3 | None
    yaw_rad: float | None


class Rejected(NamedTuple):
    """Why a setpoint was not decoded: "frame" (unsupported frame) or "invalid"."""

    reason: str


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def _rotate(x: float, y: float, yaw: float) -> tuple[float, float]:
    c, s = math.cos(yaw), math.sin(yaw)
    return x * c - y * s, x * s + y * c


def _velocity(msg: Any, body: bool, yaw: float) -> Vec3 | Rejected:
    if not _finite(msg.vx, msg.vy, msg.vz) or max(abs(msg.vx), abs(msg.vy), abs(msg.vz)) >= MAX_VELOCITY_MPS:
        return Rejected("invalid")
    vx, vy = _rotate(msg.vx, msg.vy, yaw) if body else (msg.vx, msg.vy)
    return (vx, vy, msg.vz)


def decode_local(msg: Any, frames: tuple[int, ...], cur: Vec3, origin_ned: Vec3 | None, yaw: float) -> Target | Rejected:
    """SET_POSITION_TARGET_LOCAL_NED -> Target in the process origin's NED frame."""
    frame, mask = msg.coordinate_frame, msg.type_mask
    if frame not in frames:
        return Rejected("frame")
    if mask & FORCE_SET and not mask & ACC_IGNORE:
        return Rejected("invalid")
    body = frame in BODY_FRAMES
    pos = vel = None
    if not mask & POS_IGNORE:
        if not _finite(msg.x, msg.y, msg.z) or max(abs(msg.x), abs(msg.y), abs(msg.z)) > MAX_OFFSET_M:
            return Rejected("invalid")
        x, y = _rotate(msg.x, msg.y, yaw) if body else (msg.x, msg.y)
        base = (origin_ned or cur) if frame == mavlink.MAV_FRAME_LOCAL_NED else cur
        pos = (base[0] + x, base[1] + y, base[2] + msg.z)
    if not mask & VEL_IGNORE:
        v = _velocity(msg, body, yaw)
        if isinstance(v, Rejected):
            return v
        vel = v
    new_yaw = None
    if not mask & YAW_IGNORE and _finite(msg.yaw):
        new_yaw = yaw + msg.yaw if body else msg.yaw
    return Target(pos, vel, new_yaw)


def decode_global(msg: Any, origin: GeoPoint, home_down_m: float) -> Target | Rejected:
    """SET_POSITION_TARGET_GLOBAL_INT -> Target in the process origin's NED frame."""
    mask = msg.type_mask
    if msg.coordinate_frame not in GLOBAL_FRAMES:
        return Rejected("frame")
    if mask & FORCE_SET and not mask & ACC_IGNORE:
        return Rejected("invalid")
    pos = vel = None
    if not mask & POS_IGNORE:
        lat, lon, alt = msg.lat_int / 1e7, msg.lon_int / 1e7, msg.alt
        if not _finite(alt) or not (-90 <= lat <= 90 and -180 <= lon <= 180) or abs(alt) > 1e5:
            return Rejected("invalid")
        if msg.coordinate_frame in GLOBAL_RELATIVE_FRAMES:
            alt = origin.alt_m - home_down_m + alt
        n, e, d = geodetic_to_ned(lat, lon, alt, origin)
        pos = (float(n), float(e), float(d))
        if not _finite(*pos) or max(abs(pos[0]), abs(pos[1])) > MAX_OFFSET_M:
            return Rejected("invalid")
    if not mask & VEL_IGNORE:
        v = _velocity(msg, False, 0.0)
        if isinstance(v, Rejected):
            return v
        vel = v
    yaw = msg.yaw if not mask & YAW_IGNORE and _finite(msg.yaw) else None
    return Target(pos, vel, yaw)
