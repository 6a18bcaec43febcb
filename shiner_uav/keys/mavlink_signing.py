"""MAVLink 2 signing provisioning: send a vehicle its 32-byte key with SETUP_SIGNING.

What the autopilot does with it (ArduPilot libraries/GCS_MAVLink/GCS_Signing.cpp): it saves
the key and `initial_timestamp` (10 microsecond units since 2015-01-01) in its storage,
activates it at once on every channel and signs everything it sends from then on; it sends
no reply. Unsigned packets are then refused except RADIO_STATUS (and, on ArduPilot, its
USB channel 0). So the provisioning is confirmed here by the vehicle's next packets: with
our side signing and refusing unsigned packets, a HEARTBEAT that arrives from the vehicle
was signed with the new key. Provision over USB or a cable on the bench: a key sent over a
radio link is sent in clear.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

MAVLINK_EPOCH_UNIX_S = 1420070400  # 2015-01-01T00:00:00Z, the signing timestamp's epoch
GCS_SYSTEM = 255
GCS_COMPONENT = 190  # MAV_COMP_ID_MISSIONPLANNER: a ground station


class ProvisioningError(Exception):
    """Provisioning could not be done or confirmed; one line saying why."""


@dataclass(frozen=True)
class ProvisioningResult:
    sysid: int
    initial_timestamp: int
    confirmed: bool
    detail: str


def signing_timestamp(unix_s: float) -> int:
    """A MAVLink signing timestamp (10 us units since 2015-01-01) for unix time `unix_s`."""
    return max(0, int((unix_s - MAVLINK_EPOCH_UNIX_S) * 100_000))


def provision(conn: str, sysid: int, key: bytes, *, timeout_s: float = 10.0, confirm_s: float = 5.0,
              unix_s: float | None = None) -> ProvisioningResult:
    """Send SETUP_SIGNING with `key` to vehicle `sysid` over `conn` (a pymavlink connection
    string) and wait up to `confirm_s` for a signed HEARTBEAT from it."""
    from pymavlink import mavutil

    if len(key) != 32:
        raise ProvisioningError(f"a MAVLink signing key is 32 bytes, got {len(key)}")
    try:
        m = mavutil.mavlink_connection(conn, source_system=GCS_SYSTEM, source_component=GCS_COMPONENT,
                                       dialect="ardupilotmega", autoreconnect=False)
    except Exception as exc:  # noqa: BLE001 - pymavlink raises OSError, ValueError, serial errors
        raise ProvisioningError(f"--connect {conn}: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None
    try:
        deadline = time.monotonic() + timeout_s
        heard = False
        while time.monotonic() < deadline:
            if conn.startswith("udpout") or conn.startswith("udp:"):
                m.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            msg = m.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if msg is not None and msg.get_srcSystem() == sysid and msg.get_srcComponent() == 1:
                heard = True
                break
        if not heard:
            raise ProvisioningError(f"no HEARTBEAT from sysid {sysid} on {conn} within {timeout_s:g} s")
        stamp = signing_timestamp(time.time() if unix_s is None else unix_s)
        m.mav.setup_signing_send(sysid, 1, list(key), stamp)
        # from now on we sign, and accept from the vehicle only what is signed with the new key
        m.setup_signing(bytes(key), sign_outgoing=True, allow_unsigned_callback=lambda _mav, _id: False,
                        initial_timestamp=stamp + 1, link_id=0)
        deadline = time.monotonic() + confirm_s
        while time.monotonic() < deadline:
            msg = m.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if msg is not None and msg.get_srcSystem() == sysid and getattr(msg, "_signed", False):
                return ProvisioningResult(sysid, stamp, True, "the vehicle signs with the new key")
        return ProvisioningResult(sysid, stamp, False,
                                  f"SETUP_SIGNING sent, but no signed HEARTBEAT came back within {confirm_s:g} s "
                                  "(does this autopilot support MAVLink 2 signing on this port?)")
    finally:
        m.close()
