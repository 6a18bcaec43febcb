"""Vehicle link: one interface (base.VehicleLink), two backends (pymavlink default, mavsdk)."""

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
