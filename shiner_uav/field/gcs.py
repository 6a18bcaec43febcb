"""A minimal ground station: land a vehicle whose companion (agent) is gone, as an operator would.

Used when the orchestrator killed an agent on purpose (fault scenario) or one
died: the vehicle sits in GUIDED/OFFBOARD hovering after its setpoint
timeout, and someone has to bring it down. Sends MAV_CMD_NAV_LAND over a
separate MAVLink link of the mock (blocking pymavlink; call it in a thread).
"""

from __future__ import annotations

import time

from pymavlink import mavutil

GCS_SYSID = 255
GCS_COMPID = 190


def command_land(connect: str, sysid: int, timeout_s: float = 10.0) -> bool:
    """Send NAV_LAND to `sysid` over `connect` until it is ACCEPTED; True on success."""
    conn = mavutil.mavlink_connection(connect, source_system=GCS_SYSID, source_component=GCS_COMPID,
                                      autoreconnect=True)
    try:
        deadline = time.monotonic() + timeout_s
        next_send = 0.0
        while time.monotonic() < deadline:
            now = time.monotonic()
            if now >= next_send:
                conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID,
                                        0, 0, mavutil.mavlink.MAV_STATE_ACTIVE)
                conn.mav.command_long_send(sysid, 1, mavutil.mavlink.MAV_CMD_NAV_LAND, 0,
                                           0, 0, 0, float("nan"), float("nan"), float("nan"), 0)
                next_send = now + 0.5
            msg = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.1)
            if (msg is not None and msg.get_srcSystem() == sysid
                    and msg.command == mavutil.mavlink.MAV_CMD_NAV_LAND):
                if msg.result == mavutil.mavlink.MAV_RESULT_ACCEPTED:
                    return True
        return False
    finally:
        conn.close()
