"""Vehicle link: one interface (base.VehicleLink), two backends (pymavlink default, mavsdk).

- pymavlink_link.PymavlinkLink: pymavlink's MAVLink 2 codec on asyncio transports (UDP in/out, TCP,
  serial), everything on the event loop; tlog, optional MAVLink 2 signing (signing_key=32 bytes,
  see load_signing_key); counters: messages, bad_packets, wrong_sysid, other_component,
  ack_not_for_us, sent, send_dropped, setpoints. Its parts: pymavlink_decode (what it hears),
  pymavlink_commands (what it tells the vehicle), signing (keys, signing state).
- mavsdk_link.MavsdkLink: the mavsdk 4.x package. Counters messages, other_component, setpoints,
  send_dropped; with a tlog (raw transport) also bad_packets, wrong_sysid, sent. No signing. Its
  parts: mavsdk_telemetry (what it hears), mavsdk_commands (what it tells the vehicle), mavsdk_raw
  (our own transport under MAVSDK), mavsdk_log (libmavsdk's log lines to Python logging).
- base: the interface, the state, the constants and what both backends share (LinkAttributes,
  LinkResources); telemetry: the streams asked for and the health reports decoded, for both.
- connstr: connection strings (pymavlink forms) and their MAVSDK URLs; modes: mode numbers and names.
Both identify as (sysid, 191) ONBOARD_CONTROLLER and talk to (sysid, 1).
"""

from __future__ import annotations

from pathlib import Path

from shiner_uav.clock import Clock
from shiner_uav.link.base import CommandRejected, LinkError, SensorSpec, VehicleLink, VehicleState

BACKENDS = ("pymavlink", "mavsdk")

__all__ = ["BACKENDS", "CommandRejected", "LinkError", "SensorSpec", "VehicleLink", "VehicleState", "open_link"]


def open_link(backend: str, connect: str, sysid: int, clock: Clock, sensor: SensorSpec,
              tlog_path: str | Path | None = None, **kwargs: object) -> VehicleLink:
    """Build (not open) a link of the named backend; call ``await link.open()`` next.

    connect is a pymavlink connection string (udpin:/udpout:/tcp:/serial device with baud);
    extra keyword arguments go to the backend (e.g. signing_key for pymavlink).
    """
    if not (1 <= int(sysid) <= 255):
        raise LinkError(f"sysid must be 1-255, got {sysid}")
    if backend == "pymavlink":
        from shiner_uav.link.pymavlink_link import PymavlinkLink

        return PymavlinkLink(connect, sysid, clock, sensor, tlog_path=tlog_path, **kwargs)  # type: ignore[arg-type]
    if backend == "mavsdk":
        from shiner_uav.link.mavsdk_link import MavsdkLink

        return MavsdkLink(connect, sysid, clock, sensor, tlog_path=tlog_path, **kwargs)  # type: ignore[arg-type]
    raise LinkError(f"unknown link backend {backend!r} (expected one of {', '.join(BACKENDS)})")
