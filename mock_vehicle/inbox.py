"""Incoming messages of the autopilot core: addressing checks and dispatch to the handlers.

Messages for another system or component (target_system / target_component) are ignored
and counted, as ArduPilot's GCS_MAVLINK::accept_packet and PX4's MavlinkReceiver do;
our own echo is dropped. Setpoints are decoded (setpoints.py) and handed to the flavour,
SETUP_SIGNING stores the key (GCS_Signing.cpp), the rest goes to commands, telemetry or
the ground-station services.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mock_vehicle import commands, telemetry
from mock_vehicle.setpoints import Rejected, decode_global, decode_local

if TYPE_CHECKING:
    from mock_vehicle.autopilot import Autopilot


def handle(ap: Autopilot, msg: Any, link_id: int) -> None:
    """One decoded message from link_id, the autopilot awake."""
    ap.counters["messages_in"] += 1
    src = (msg.get_srcSystem(), msg.get_srcComponent())
    if src[0] == ap.sysid and src[1] == 1:
        return  # our own echo
    target = getattr(msg, "target_system", None)
    tcomp = getattr(msg, "target_component", None)
    if (target is not None and target not in (0, ap.sysid)) or (tcomp is not None and tcomp not in (0, 1)):
        ap.counters["wrong_target"] += 1
        return
    mtype = msg.get_type()
    if mtype == "HEARTBEAT":
        ap.link_monitor.heard(src, ap.now_s)
    elif mtype in ("COMMAND_LONG", "COMMAND_INT"):
        commands.handle(ap, msg, link_id, src)
    elif mtype == "SET_MODE":
        result = ap.set_mode(msg.custom_mode, src) if msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED \
            else commands.UNSUPPORTED
        commands.ack(ap, mavlink.MAVLINK_MSG_ID_SET_MODE, result, link_id, src)
    elif mtype == "SET_POSITION_TARGET_LOCAL_NED":
        _setpoint(ap, decode_local(msg, ap.flavour.setpoint_frames(), ap.body.position_ned_m,
                                    ap.ekf_origin_ned, ap.control.yaw_rad), src)
    elif mtype == "SET_POSITION_TARGET_GLOBAL_INT":
        home_down = (ap.home_ned or ap.body.position_ned_m)[2]
        _setpoint(ap, decode_global(msg, ap.origin, home_down), src)
    elif mtype == "SETUP_SIGNING":
        _setup_signing(ap, msg)
    elif mtype == "TIMESYNC":
        if msg.tc1 == 0:
            ap.send(mavlink.MAVLink_timesync_message(int(ap.t_boot_s * 1e9), msg.ts1), link_id)
    elif mtype == "REQUEST_DATA_STREAM" and ap.flavour.streams_data_groups:
        telemetry.request_data_stream(ap, msg, link_id)
    elif not ap.services.handle(msg, link_id, src):
        ap.counters["ignored_message"] += 1


def _setpoint(ap: Autopilot, target: Any, src: tuple[int, int]) -> None:
    if ap.flavour.setpoints_ignored(ap):
        ap.counters["ignored_setpoint"] += 1
        return
    if isinstance(target, Rejected):
        ap.counters["bad_setpoint"] += 1
        ap.flavour.reject_target(ap, target.reason)
        return
    if target.pos is None and target.vel is None:
        ap.counters["ignored_setpoint"] += 1  # acceleration-only targets are not emulated
        ap.flavour.reject_target(ap, "acceleration")
        return
    if target.yaw_rad is not None:
        ap.control.yaw_rad = (target.yaw_rad + math.pi) % (2 * math.pi) - math.pi
    ap.flavour.accept_target(ap, target, src)


def _setup_signing(ap: Autopilot, msg: Any) -> None:
    """GCS_Signing.cpp handle_setup_signing: store the key and timestamp, enable on every link."""
    key = bytes(msg.secret_key)
    ap.signing_key = None if (not any(key) and msg.initial_timestamp == 0) else key
    ap.signing_timestamp = int(msg.initial_timestamp)
    ap.signing_changed = True
    ap.event("signing", enabled=ap.signing_key is not None)
