"""COMMAND_LONG / COMMAND_INT handling: one function per MAV_CMD, answered with COMMAND_ACK.

As ArduPilot's GCS_MAVLINK::handle_command_int_packet / GCS_MAVLink_Copter.cpp and PX4's
Commander::handle_command: the ACK goes back at once on the link that asked, addressed
to the sender; unknown commands are UNSUPPORTED.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mock_vehicle import telemetry
from mock_vehicle.flavour import ACCEPTED, DENIED, FAILED, TEMP_REJECTED, UNSUPPORTED, finite
from shiner_uav.core.geodesy import geodetic_to_ned

if TYPE_CHECKING:
    from mock_vehicle.autopilot import Autopilot

__all__ = ["ACCEPTED", "DENIED", "FAILED", "TEMP_REJECTED", "UNSUPPORTED", "ack", "handle"]

Src = tuple[int, int]


def ack(ap: Autopilot, command: int, result: int, link_id: int, src: Src) -> None:
    """COMMAND_ACK to the sender on its link."""
    if result != ACCEPTED:
        ap.counters["rejected_command"] += 1
    ap.send(mavlink.MAVLink_command_ack_message(command, result, 0, 0, src[0], src[1]), link_id)


def handle(ap: Autopilot, msg: Any, link_id: int, src: Src) -> None:
    """Dispatch a COMMAND_LONG or COMMAND_INT."""
    if msg.get_type() == "COMMAND_INT":
        p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.x / 1e7, msg.y / 1e7, msg.z]
        frame: int | None = msg.frame
    else:
        p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        frame = None
    handler = HANDLERS.get(msg.command)
    if handler is None:
        ap.counters["unknown_command"] += 1
        ack(ap, msg.command, UNSUPPORTED, link_id, src)
        return
    result = handler(ap, p, link_id, src, frame)
    if result is not None:
        ack(ap, msg.command, result, link_id, src)


def _set_mode(ap: Autopilot, p: list[float], link_id: int, src: Src, frame: int | None) -> int:
    custom, result = ap.flavour.decode_set_mode(p)
    return result if custom is None else ap.set_mode(custom, src)


def _arm(ap: Autopilot, p: list[float], link_id: int, src: Src, frame: int | None) -> int:
    if not finite(p[0]):
        return DENIED
    if p[0] == 1.0:
        return ap.arm(force=p[1] == ap.flavour.arm_force_magic, src=src)
    if p[0] == 0.0:
        return ap.disarm(force=p[1] == ap.flavour.disarm_force_magic)
    return DENIED


def _takeoff(ap: Autopilot, p: list[float], link_id: int, src: Src, frame: int | None) -> int:
    return ap.flavour.takeoff(ap, p, frame, src)


def _land(ap: Autopilot, p: list[float], link_id: int, src: Src, frame: int | None) -> int:
    return ap.set_mode(ap.flavour.land_mode, src)


def _rtl(ap: Autopilot, p: list[float], link_id: int, src: Src, frame: int | None) -> int:
    return ap.set_mode(ap.flavour.rtl_mode, src)


def _loiter(ap: Autopilot, p: list[float], link_id: int, src: Src, frame: int | None) -> int:
    return ap.set_mode(ap.flavour.loiter_mode, src)


def _set_message_interval(ap: Autopilot, p: list[float], link_id: int, src: Src, frame: int | None) -> int:
    if not finite(p[0], p[1]):
        return FAILED
    msg_id, interval_us = int(p[0]), p[1]
    if msg_id not in telemetry.STREAMABLE:
        return FAILED
    if interval_us < 0:
        ap.streams.set_interval(link_id, msg_id, None, ap.now_s)
    elif interval_us == 0:
        ap.streams.reset_message(link_id, msg_id, ap.now_s)
    else:
        ap.streams.set_interval(link_id, msg_id, interval_us / 1e6, ap.now_s)
    return ACCEPTED


def _get_message_interval(ap: Autopilot, p: list[float], link_id: int, src: Src, frame: int | None) -> int | None:
    if not finite(p[0]) or int(p[0]) not in telemetry.STREAMABLE:
        return FAILED
    msg_id = int(p[0])
    interval = ap.streams.interval_s(link_id, msg_id)
    ack(ap, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, ACCEPTED, link_id, src)
    ap.send(mavlink.MAVLink_message_interval_message(msg_id, -1 if interval is None else int(interval * 1e6)), link_id)
    return None


def _request_message(ap: Autopilot, p: list[float], link_id: int, src: Src, frame: int | None) -> int | None:
    if not finite(p[0]) or int(p[0]) not in telemetry.BUILDERS:
        return FAILED
    msg = telemetry.build(ap, int(p[0]))
    if msg is None and ap.flavour.request_unavailable_result != ACCEPTED:
        return ap.flavour.request_unavailable_result
    ack(ap, mavlink.MAV_CMD_REQUEST_MESSAGE, ACCEPTED, link_id, src)
    if msg is not None:
        ap.send(msg, link_id)
    return None


def _request_capabilities(ap: Autopilot, p: list[float], link_id: int, src: Src, frame: int | None) -> int | None:
    if p[0] != 1.0:
        return ACCEPTED
    ack(ap, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, ACCEPTED, link_id, src)
    ap.send(ap.flavour.autopilot_version(ap), link_id)
    return None


def _change_speed(ap: Autopilot, p: list[float], link_id: int, src: Src, frame: int | None) -> int:
    speed = p[1]
    if not finite(speed, p[0]) or speed <= 0.0 or speed > 100.0:
        return DENIED  # target speed must be larger than zero (and a speed a copter can fly)
    if int(p[0]) not in (0, 1):  # only ground (and air-as-ground) speed is emulated
        return FAILED
    ap.speed_override_mps = speed
    ap.apply_limits()
    return ACCEPTED


def _reposition(ap: Autopilot, p: list[float], link_id: int, src: Src, frame: int | None) -> int:
    lat, lon, alt = p[4], p[5], p[6]
    if not finite(lat, lon) or not (-90 <= lat <= 90 and -180 <= lon <= 180):
        return DENIED
    if not ap.armed or ap.landed or not ap.position_ok():
        return TEMP_REJECTED if ap.flavour.name == "px4" else FAILED
    here_alt = ap.origin.alt_m - ap.body.position_ned_m[2]
    n, e, d = geodetic_to_ned(lat, lon, alt if finite(alt) and abs(alt) < 1e5 else here_alt, ap.origin)
    return ap.flavour.reposition(ap, (float(n), float(e), float(d)), p, src)


def _flight_termination(ap: Autopilot, p: list[float], link_id: int, src: Src, frame: int | None) -> int:
    """MAV_CMD_DO_FLIGHTTERMINATION: param1 > 0.5 stops the motors at once (the vehicle falls)."""
    if not finite(p[0]) or p[0] <= 0.5:
        return FAILED
    if ap.armed:
        ap.disarm(force=True, reason="flight_termination")
    return ACCEPTED


def _reboot(ap: Autopilot, p: list[float], link_id: int, src: Src, frame: int | None) -> int:
    """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN param1 = 1: reboot the autopilot, only while disarmed."""
    if not finite(p[0]) or p[0] != 1.0:
        return UNSUPPORTED
    if ap.armed:
        return FAILED
    ap.request_reboot()
    return ACCEPTED


HANDLERS: dict[int, Callable[..., int | None]] = {
    mavlink.MAV_CMD_DO_SET_MODE: _set_mode,
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM: _arm,
    mavlink.MAV_CMD_NAV_TAKEOFF: _takeoff,
    mavlink.MAV_CMD_NAV_LAND: _land,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: _rtl,
    mavlink.MAV_CMD_NAV_LOITER_UNLIM: _loiter,
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: _set_message_interval,
    mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: _get_message_interval,
    mavlink.MAV_CMD_REQUEST_MESSAGE: _request_message,
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _request_capabilities,
    mavlink.MAV_CMD_DO_CHANGE_SPEED: _change_speed,
    mavlink.MAV_CMD_DO_REPOSITION: _reposition,
    mavlink.MAV_CMD_DO_FLIGHTTERMINATION: _flight_termination,
    mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: _reboot,
}
