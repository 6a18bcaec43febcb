"""A minimal ground station on a vehicle's second MAVLink link: land it, or change its mode as a pilot would.

Used when a vehicle's agent is gone (killed on purpose by a fault scenario, or
died): the vehicle hovers after its setpoint timeout and someone has to bring
it down (MAV_CMD_NAV_LAND); and by the fault injector for a pilot taking over
(MAV_CMD_DO_SET_MODE, ArduPilot [1, mode number], PX4 [1, main, sub];
shiner_uav.link.modes has the numbers). Blocking pymavlink: call it in a thread.
With --secure the vehicle signs and refuses unsigned packets: the ground station then
signs with the vehicle's MAVLink key and accepts only answers signed with it.
"""

from __future__ import annotations

import os
import time

os.environ.setdefault("MAVLINK20", "1")  # before mavutil: MAVLink 2 (signing needs it), as the link does

from pymavlink import mavutil  # noqa: E402

from shiner_uav.link.modes import ARDUCOPTER_NUMBERS, PX4, PX4_NUMBERS, normalise_mode  # noqa: E402

GCS_SYSID = 255
GCS_COMPID = 190


def mode_params(flavour: str, mode: str) -> tuple[float, float, float]:
    """DO_SET_MODE param1..3 for a mode name; ValueError for a mode the flavour does not have."""
    name = normalise_mode(mode)
    if flavour == PX4:
        if name not in PX4_NUMBERS:
            raise ValueError(f"PX4 has no mode {mode!r}")
        main, sub = PX4_NUMBERS[name]
        return 1.0, float(main), float(sub)
    if name not in ARDUCOPTER_NUMBERS:
        raise ValueError(f"ArduCopter has no mode {mode!r}")
    return 1.0, float(ARDUCOPTER_NUMBERS[name]), 0.0


def _command(connect: str, sysid: int, command: int, params: tuple[float, ...], timeout_s: float,
             signing_key: bytes | None = None) -> bool:
    """Send COMMAND_LONG `command` to `sysid` every 0.5 s until it is ACCEPTED (True) or timeout_s passes
    (signed with `signing_key` if given)."""
    conn = mavutil.mavlink_connection(connect, source_system=GCS_SYSID, source_component=GCS_COMPID,
                                      autoreconnect=True, dialect="ardupilotmega")
    if signing_key is not None:
        from shiner_uav.keys.mavlink_signing import signing_timestamp

        conn.setup_signing(bytes(signing_key), sign_outgoing=True, allow_unsigned_callback=lambda _m, _i: False,
                           initial_timestamp=signing_timestamp(time.time()), link_id=0)
    p = list(params) + [0.0] * (7 - len(params))
    try:
        deadline = time.monotonic() + timeout_s
        next_send = 0.0
        while time.monotonic() < deadline:
            now = time.monotonic()
            if now >= next_send:
                conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID,
                                        0, 0, mavutil.mavlink.MAV_STATE_ACTIVE)
                conn.mav.command_long_send(sysid, 1, command, 0, *p)
                next_send = now + 0.5
            msg = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.1)
            if msg is not None and msg.get_srcSystem() == sysid and msg.command == command:
                if msg.result == mavutil.mavlink.MAV_RESULT_ACCEPTED:
                    return True
        return False
    finally:
        conn.close()


def command_land(connect: str, sysid: int, timeout_s: float = 10.0, signing_key: bytes | None = None) -> bool:
    """NAV_LAND to `sysid` over `connect` until it is ACCEPTED; True on success."""
    nan = float("nan")
    return _command(connect, sysid, mavutil.mavlink.MAV_CMD_NAV_LAND, (0, 0, 0, nan, nan, nan, 0), timeout_s,
                    signing_key)


def command_mode(connect: str, sysid: int, flavour: str, mode: str, timeout_s: float = 10.0,
                 signing_key: bytes | None = None) -> bool:
    """DO_SET_MODE `mode` to `sysid` over `connect` until it is ACCEPTED; True on success."""
    return _command(connect, sysid, mavutil.mavlink.MAV_CMD_DO_SET_MODE, mode_params(flavour, mode), timeout_s,
                    signing_key)
