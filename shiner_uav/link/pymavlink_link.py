"""VehicleLink over pymavlink's MAVLink 2 codec, on asyncio transports (the default backend).

This module holds the link's life: the codec, the transport, the tlog, our 1 Hz HEARTBEAT, the
velocity setpoints out and waiting for the vehicle's HEARTBEAT. What it hears is decoded in
pymavlink_decode.PymavlinkDecoder, the commands are pymavlink_commands.PymavlinkCommands, the
signing key comes from signing (load_signing_key is importable from here too).
"""

from __future__ import annotations

import asyncio
import logging
import os
from pathlib import Path
from typing import Any, Callable

os.environ.setdefault("MAVLINK20", "1")  # for any mavutil user in this process: MAVLink 2

from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402

from shiner_uav.clock import Clock  # noqa: E402
from shiner_uav.link.base import (AUTOPILOT_COMPONENT, HEARTBEAT_PERIOD_S, OWN_COMPONENT,  # noqa: E402
                                  TYPE_MASK_VELOCITY, LinkError, LinkResources, SensorSpec, VehicleState,
                                  check_velocity_ned)
from shiner_uav.link.connstr import Endpoint, parse_connection  # noqa: E402
from shiner_uav.link.plausibility import PositionFilter  # noqa: E402
from shiner_uav.link.pymavlink_commands import PymavlinkCommands  # noqa: E402
from shiner_uav.link.pymavlink_decode import PymavlinkDecoder  # noqa: E402
from shiner_uav.link.signing import load_signing_key, start_signing  # noqa: E402
from shiner_uav.link.telemetry import StatustextChunks, StreamRequests  # noqa: E402
from shiner_uav.link.transport import Transport, make_transport  # noqa: E402
from shiner_uav.link.waiters import Waiters  # noqa: E402

__all__ = ["PymavlinkLink", "load_signing_key", "message_id"]

log = logging.getLogger(__name__)


def message_id(name: str) -> int:
    """MAVLink message id of a message name; LinkError naming it if the dialect lacks it."""
    msg_id = getattr(mavlink2, f"MAVLINK_MSG_ID_{name.upper()}", None)
    if msg_id is None:
        raise LinkError(f"unknown MAVLink message {name!r}")
    return int(msg_id)


class _Sink:
    """File-like object pymavlink's MAVLink.send() writes packed packets into."""

    def __init__(self, write: Callable[[bytes], None]) -> None:
        self.write = write


class PymavlinkLink(PymavlinkCommands, PymavlinkDecoder, StreamRequests, LinkResources):
    """One vehicle (autopilot sysid, component 1) over one MAVLink connection.

    We speak as (sysid, 191) with a HEARTBEAT type ONBOARD_CONTROLLER at 1 Hz. Messages from other
    system ids are counted and ignored; HEARTBEAT and telemetry only from component 1.
    Commands use COMMAND_LONG, 0.5 s per attempt and 3 retries (as MAVSDK does).
    """

    def __init__(self, conn_str: str, sysid: int, clock: Clock, sensor: SensorSpec | None = None,
                 tlog_path: str | Path | None = None, *, signing_key: bytes | None = None,
                 allow_unsigned: bool = False, command_timeout_s: float = 0.5, command_retries: int = 3,
                 mode_confirm_timeout_s: float = 3.0, stream_timeout_s: float = 3.0,
                 link_id: int = 0) -> None:
        if not (1 <= int(sysid) <= 255):
            raise LinkError(f"sysid must be 1-255, got {sysid}")
        self.endpoint: Endpoint = parse_connection(conn_str)
        self.sysid = int(sysid)
        self.clock = clock
        self.sensor = sensor or SensorSpec()
        self._sensor_msg = self.sensor.message.upper() if self.sensor.kind == "message" else ""
        if self._sensor_msg:
            message_id(self._sensor_msg)
        self.tlog_path = Path(tlog_path) if tlog_path else None
        self.command_timeout_s = command_timeout_s
        self.command_retries = command_retries
        self.mode_confirm_timeout_s = mode_confirm_timeout_s
        self.stream_timeout_s = stream_timeout_s
        self.counters: dict[str, int] = {
            "messages": 0, "bad_packets": 0, "wrong_sysid": 0, "other_component": 0,
            "ack_not_for_us": 0, "sent": 0, "send_dropped": 0, "setpoints": 0, "bad_values": 0,
            "implausible_positions": 0,
        }
        self.position_filter = PositionFilter()
        self._chunks = StatustextChunks()
        self.mav = mavlink2.MAVLink(_Sink(self._write), srcSystem=self.sysid, srcComponent=OWN_COMPONENT)
        self.mav.robust_parsing = True
        if signing_key is not None:
            start_signing(self.mav, signing_key, link_id, allow_unsigned)
        self._fields: dict[str, Any] = {}
        self._reset_state()
        self._transport: Transport | None = None
        self._tlog = None
        self._waiters = Waiters(clock)  # messages from the vehicle
        self._command_lock: asyncio.Lock | None = None
        self._tasks: list[asyncio.Task] = []
        self._t0 = clock.now()
        self.last_seen: dict[str, float] = {}  # message type -> clock time, from the vehicle
        self.stream_method: str | None = None  # "SET_MESSAGE_INTERVAL" | "REQUEST_DATA_STREAM"
        self.missing_streams: list[str] = []
        self.streams_requested_s: float | None = None
        self.home_amsl_m: float | None = None
        self.taps: list[Callable[[Any], None]] = []  # see every decoded message, any sender (probe.py)

    # ---------------------------------------------------------------- state
    def _reset_state(self) -> None:
        self._fields = {f: getattr(VehicleState(), f) for f in VehicleState.__dataclass_fields__}
        self._custom_mode: int | None = None
        self._snapshot: VehicleState | None = None

    def state(self) -> VehicleState:
        """The latest snapshot (no I/O). Frozen, so one object serves every caller until the
        next message from the vehicle changes a field (the agent asks several times a tick)."""
        snap = self._snapshot
        if snap is None:
            snap = self._snapshot = VehicleState(**self._fields)
        return snap

    # ---------------------------------------------------------------- lifecycle
    async def open(self) -> None:
        """Open the transport and the tlog, start the 1 Hz HEARTBEAT."""
        if self._transport is not None:
            return
        self._command_lock = asyncio.Lock()
        self._open_tlog()
        transport = make_transport(self.endpoint, self._on_data)
        await transport.open()
        self._transport = transport
        self._t0 = self.clock.now()
        self._tasks.append(asyncio.ensure_future(self._heartbeat_loop()))

    async def close(self) -> None:
        """Stop the HEARTBEAT, close the transport and the tlog."""
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            try:
                await task
            except (asyncio.CancelledError, Exception):
                pass
        self._tasks.clear()
        await self._release_io()

    async def _heartbeat_loop(self) -> None:
        while True:
            self.send_heartbeat()
            if self._tlog is not None:
                self._tlog.flush()
            await self.clock.sleep(HEARTBEAT_PERIOD_S)

    def send_heartbeat(self) -> None:
        """One HEARTBEAT as an onboard controller (autopilot INVALID)."""
        self._send(mavlink2.MAVLink_heartbeat_message(
            mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0,
            mavlink2.MAV_STATE_ACTIVE, 3))

    # ---------------------------------------------------------------- output
    def _write(self, data: bytes) -> None:
        if self._transport is None or not self._transport.write(data):
            self.counters["send_dropped"] += 1
            return
        self.counters["sent"] += 1
        self._tlog_write(data)

    def _send(self, msg: Any) -> None:
        self.mav.send(msg)

    def time_boot_ms(self) -> int:
        """Milliseconds since open() on the link clock (wraps at 2**32)."""
        return int((self.clock.now() - self._t0) * 1000.0) & 0xFFFFFFFF

    def send_velocity_ned(self, vn_mps: float, ve_mps: float, vd_mps: float) -> None:
        """SET_POSITION_TARGET_LOCAL_NED, frame LOCAL_NED, velocity only (type_mask 3527), to (sysid, 1)."""
        check_velocity_ned(vn_mps, ve_mps, vd_mps)
        self._send(mavlink2.MAVLink_set_position_target_local_ned_message(
            self.time_boot_ms(), self.sysid, AUTOPILOT_COMPONENT, mavlink2.MAV_FRAME_LOCAL_NED,
            TYPE_MASK_VELOCITY, 0.0, 0.0, 0.0, float(vn_mps), float(ve_mps), float(vd_mps),
            0.0, 0.0, 0.0, 0.0, 0.0))
        self.counters["setpoints"] += 1

    # ---------------------------------------------------------------- VehicleLink
    async def wait_heartbeat(self, timeout_s: float) -> None:
        """Return at the next HEARTBEAT from (sysid, 1), or at once if one came in the last 1.5 s."""
        last = self._fields["heartbeat_time_s"]
        if last is not None and self.clock.now() - last <= 1.5 * HEARTBEAT_PERIOD_S:
            return
        msg = await self._waiters.first(lambda m: m.get_type() == "HEARTBEAT", timeout_s)
        if msg is None:
            raise LinkError(f"no HEARTBEAT from system {self.sysid} component 1 on {self.endpoint} "
                            f"within {timeout_s:g} s")

    def _message_id(self, name: str) -> int:
        return message_id(name)
