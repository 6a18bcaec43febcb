"""VehicleLink over the ``mavsdk`` 4.x package (ctypes wrapper of libcmavsdk): the link's life.

MAVSDK speaks as (sysid, 191), a companion computer. This module opens MAVSDK, finds the vehicle,
waits for its HEARTBEAT, asks for the streams and closes everything again; the work is in mixins:
  mavsdk_telemetry.MavsdkTelemetry  Telemetry subscriptions and MavlinkDirect messages -> the state;
  mavsdk_commands.MavsdkCommands    commands, modes, arming, take-off and velocity setpoints;
  mavsdk_raw.RawChannel             our own transport under a ``raw://`` connection;
and mavsdk_log routes libmavsdk's log lines to Python logging.

Two ways to reach the vehicle:
  direct: ``add_any_connection(url)`` with the pymavlink string translated (udpout:H:P ->
          udpout://H:P, udpin -> udpin://, tcp -> tcpout://, serial -> serial:///dev/X:baud);
  raw:    our own asyncio transport, bytes passed to MAVSDK through a ``raw://`` connection. Used
          when a tlog is asked for (MAVSDK has no tlog) and then also counts bad packets and
          other system ids like the pymavlink backend.
MAVSDK callbacks arrive on its own threads and are handed to the loop with call_soon_threadsafe.
"""

from __future__ import annotations

import asyncio
import logging
from pathlib import Path
from typing import Any, Awaitable, Callable, TypeVar

from shiner_uav.clock import Clock
from shiner_uav.link.base import HEARTBEAT_PERIOD_S, OWN_COMPONENT, LinkError, LinkResources, SensorSpec, VehicleState
from shiner_uav.link.connstr import Endpoint, mavsdk_url, parse_connection
from shiner_uav.link.mavsdk_commands import MavsdkCommands
from shiner_uav.link.mavsdk_log import route_mavsdk_log
from shiner_uav.link.mavsdk_raw import RawChannel
from shiner_uav.link.mavsdk_telemetry import MavsdkTelemetry
from shiner_uav.link.plausibility import PositionFilter
from shiner_uav.link.telemetry import StatustextChunks, StreamRequests
from shiner_uav.link.waiters import Waiters

log = logging.getLogger(__name__)

T = TypeVar("T")


class MavsdkLink(MavsdkCommands, MavsdkTelemetry, RawChannel, StreamRequests, LinkResources):
    """VehicleLink over MAVSDK; same constructor shape as PymavlinkLink."""

    def __init__(self, conn_str: str, sysid: int, clock: Clock, sensor: SensorSpec | None = None,
                 tlog_path: str | Path | None = None, *, raw_transport: bool | None = None,
                 mode_confirm_timeout_s: float = 3.0, stream_timeout_s: float = 3.0,
                 command_timeout_s: float = 5.0, signing_key: bytes | None = None,
                 setpoints: str = "auto") -> None:
        if signing_key is not None:
            raise LinkError("the mavsdk backend cannot sign MAVLink: use --backend pymavlink with a signing key")
        if not (1 <= int(sysid) <= 255):
            raise LinkError(f"sysid must be 1-255, got {sysid}")
        self.endpoint: Endpoint = parse_connection(conn_str)
        self.url = mavsdk_url(self.endpoint)
        self.sysid = int(sysid)
        self.clock = clock
        self.sensor = sensor or SensorSpec()
        self._sensor_msg = self.sensor.message.upper() if self.sensor.kind == "message" else ""
        self.tlog_path = Path(tlog_path) if tlog_path else None
        # raw: our own transport (a tlog; a serial port, reopened after a hang-up or a USB reboot)
        self.raw = (bool(raw_transport) if raw_transport is not None
                    else self.tlog_path is not None or self.endpoint.kind == "serial")
        self.mode_confirm_timeout_s = mode_confirm_timeout_s
        self.stream_timeout_s = stream_timeout_s
        self.command_timeout_s = command_timeout_s
        self.counters: dict[str, int] = {"messages": 0, "other_component": 0, "setpoints": 0, "send_dropped": 0,
                                         "bad_values": 0, "implausible_positions": 0}
        self.position_filter = PositionFilter()
        self._chunks = StatustextChunks()
        if self.raw:  # only visible when the bytes pass through our own transport
            self.counters.update({"bad_packets": 0, "wrong_sysid": 0, "sent": 0})
        self._fields: dict[str, Any] = {f: getattr(VehicleState(), f) for f in VehicleState.__dataclass_fields__}
        self._loop: asyncio.AbstractEventLoop | None = None
        self._mavsdk: Any = None
        self._system: Any = None
        self._plugins: dict[str, Any] = {}
        self._handles: list[tuple[Any, Any]] = []  # (plugin, unsubscribe handle)
        self._waiters = Waiters(clock)  # events: "heartbeat", "position", "sensor"
        self._heading_deg = 0.0
        self._offboard_yaw_deg = 0.0
        self._setpoint = (0.0, 0.0, 0.0)
        self._t0 = clock.now()
        if setpoints not in ("auto", "offboard", "direct"):
            raise LinkError(f"setpoints must be auto, offboard or direct, got {setpoints!r}")
        self.setpoints = setpoints
        self._transport: Any = None
        self._rx_parser: Any = None
        self._tx_parser: Any = None
        self._tlog: Any = None
        self.last_seen: dict[str, float] = {}
        self.stream_method: str | None = None
        self.missing_streams: list[str] = []
        self.home_amsl_m: float | None = None

    # ---------------------------------------------------------------- state
    def state(self) -> VehicleState:
        """The latest snapshot (no I/O)."""
        return VehicleState(**self._fields)

    async def _timed(self, awaitable: Awaitable[T], timeout_s: float, what: str) -> T:
        """Await on the link clock; LinkError naming what timed out."""
        task = asyncio.ensure_future(awaitable)
        sleeper = asyncio.ensure_future(self.clock.sleep(timeout_s))
        try:
            await asyncio.wait({task, sleeper}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            sleeper.cancel()
        if not task.done():
            task.cancel()
            raise LinkError(f"{what}: no answer from system {self.sysid} within {timeout_s:g} s")
        return task.result()

    def _threadsafe(self, fn: Callable[..., None], *args: Any) -> None:
        """fn(*args) on the loop thread (MAVSDK calls back on its own); dropped once the loop has closed."""
        loop = self._loop
        if loop is not None and not loop.is_closed():
            try:
                loop.call_soon_threadsafe(fn, *args)
            except RuntimeError:  # loop closing
                pass

    # ---------------------------------------------------------------- lifecycle
    async def open(self) -> None:
        """Start MAVSDK as (sysid, 191) companion computer and add the connection."""
        if self._mavsdk is not None:
            return
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, MavsdkConnectionError

        self._loop = asyncio.get_running_loop()
        route_mavsdk_log()
        cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        cfg.system_id = self.sysid
        cfg.component_id = OWN_COMPONENT
        self._mavsdk = Mavsdk(cfg)
        self._t0 = self.clock.now()
        try:
            if self.raw:
                await self._open_raw()
            else:
                await self._mavsdk.add_any_connection(self.url)
        except (MavsdkConnectionError, LinkError) as exc:
            self._mavsdk.destroy()
            self._mavsdk = None
            raise LinkError(f"cannot open {self.endpoint} with mavsdk ({self.url}): {exc}") from exc

    async def close(self) -> None:
        """Unsubscribe, destroy MAVSDK, close the raw transport and the tlog (the mode is left as it is)."""
        for plugin, handle in self._handles:
            try:
                plugin.unsubscribe(handle)
            except Exception:
                pass
        self._handles.clear()
        for plugin in self._plugins.values():
            destroy = getattr(plugin, "destroy", None)
            if destroy is not None:
                try:
                    destroy()
                except Exception:
                    pass
        self._plugins.clear()
        self._system = None
        if self._mavsdk is not None:
            mav, self._mavsdk = self._mavsdk, None
            mav.destroy()
        await self._release_io()

    # ---------------------------------------------------------------- discovery
    async def _discover(self, timeout_s: float) -> None:
        """Find the autopilot with our sysid among MAVSDK's systems, then subscribe to it."""
        if self._mavsdk is None:
            raise LinkError("link is not open")
        deadline = self.clock.now() + timeout_s
        first = await self._mavsdk.first_autopilot(timeout_s=max(0.1, min(timeout_s, 30.0)))
        system = None
        if first is not None and await first.get_system_id() == self.sysid:
            system = first
        while system is None and self.clock.now() < deadline:
            for candidate in await self._mavsdk.get_systems():
                if await candidate.get_system_id() == self.sysid and await candidate.has_autopilot():
                    system = candidate
                    break
            else:
                await self.clock.sleep(0.1)
        if system is None:
            raise LinkError(f"no HEARTBEAT from system {self.sysid} component 1 on {self.endpoint} "
                            f"within {timeout_s:g} s (mavsdk)")
        self._system = system
        self._subscribe()

    # ---------------------------------------------------------------- VehicleLink
    async def wait_heartbeat(self, timeout_s: float) -> None:
        """Discover the vehicle (first call), then as PymavlinkLink.wait_heartbeat."""
        start = self.clock.now()
        if self._system is None:
            await self._discover(timeout_s)
        last = self._fields["heartbeat_time_s"]
        if last is not None and self.clock.now() - last <= 1.5 * HEARTBEAT_PERIOD_S:
            return
        remaining = max(0.0, timeout_s - (self.clock.now() - start))
        if await self._waiters.first(lambda e: e == "heartbeat", remaining) is None:
            raise LinkError(f"no HEARTBEAT from system {self.sysid} component 1 on {self.endpoint} "
                            f"within {timeout_s:g} s (mavsdk)")

    def _message_id(self, name: str) -> int:
        from pymavlink.dialects.v20 import ardupilotmega as mavlink2

        msg_id = getattr(mavlink2, f"MAVLINK_MSG_ID_{name}", None)
        if msg_id is None:
            raise LinkError(f"unknown MAVLink message {name!r}")
        return int(msg_id)

    async def request_streams(self, rate_hz: float, status_rate_hz: float | None = None) -> None:
        """As PymavlinkLink.request_streams (ArduPilot streams nothing unasked, MAVSDK asks for
        nothing): SET_MESSAGE_INTERVAL through MavlinkDirect, REQUEST_DATA_STREAM fallback, check."""
        self._require_system()
        await StreamRequests.request_streams(self, rate_hz, status_rate_hz)
