"""VehicleLink over the ``mavsdk`` 4.x package (ctypes wrapper of libcmavsdk).

MAVSDK speaks as (sysid, 191), a companion computer. Telemetry (position, velocity_ned, gps_info,
battery, landed_state, heading) fills the state; HEARTBEAT (mode, armed, flavour) and the sensor
(NAMED_VALUE_FLOAT or another message) come through MavlinkDirect, so mode names are decoded
exactly as the pymavlink backend does. Action arms, takes off, lands, returns and holds. On PX4
Offboard carries take_control and the velocity setpoints (MAVSDK resends the last one at 20 Hz
while offboard is active, type_mask 2503: velocity + yaw, the yaw held at the heading of
take_control). On ArduPilot take_control is DO_SET_MODE GUIDED and the setpoints go out through
MavlinkDirect with type_mask 3527 (see take_control for why); ``setpoints=`` overrides the choice.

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
import json
import logging
import math
import struct
import time
from pathlib import Path
from typing import Any, Awaitable, Callable, TypeVar

from shiner_uav.clock import Clock
from shiner_uav.link import modes
from shiner_uav.link.waiters import Waiters
from shiner_uav.link.base import CommandRejected, LinkError, LinkResources, SensorSpec, VehicleState
from shiner_uav.link.connstr import Endpoint, mavsdk_url, parse_connection
from shiner_uav.link.plausibility import PositionFilter
from shiner_uav.link.telemetry import StatustextChunks, StreamRequests, apply_health

log = logging.getLogger(__name__)

T = TypeVar("T")

OWN_COMPONENT = 191
HEARTBEAT_PERIOD_S = 1.0
NO_ACK = -1
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_RESULT_ACCEPTED = 0
TYPE_MASK_VELOCITY = 3527
_HEALTH_MESSAGES = frozenset({"GPS_RAW_INT", "SYS_STATUS", "EKF_STATUS_REPORT", "ESTIMATOR_STATUS", "STATUSTEXT",
                              "SYSTEM_TIME"})


def _mav_result_of(result_name: str) -> int:
    """A MAVSDK Action/Offboard result name -> the nearest MAV_RESULT (-1: no answer)."""
    return {"COMMAND_DENIED": 2, "COMMAND_DENIED_LANDED_STATE_UNKNOWN": 2, "COMMAND_DENIED_NOT_LANDED": 2,
            "TIMEOUT": NO_ACK, "UNSUPPORTED": 3, "BUSY": 1, "NO_SYSTEM": NO_ACK,
            "CONNECTION_ERROR": NO_ACK}.get(result_name, 4)


class MavsdkLink(StreamRequests, LinkResources):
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

    @property
    def flavour(self) -> str | None:
        return self._fields["autopilot"]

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
        _route_mavsdk_log()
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

    async def _open_raw(self) -> None:
        from pymavlink.dialects.v20 import ardupilotmega as mavlink2

        from shiner_uav.link.transport import make_transport

        self._rx_parser = mavlink2.MAVLink(None)
        self._rx_parser.robust_parsing = True
        self._tx_parser = mavlink2.MAVLink(None)
        self._tx_parser.robust_parsing = True
        if self.tlog_path is not None:
            self.tlog_path.parent.mkdir(parents=True, exist_ok=True)
            self._tlog = open(self.tlog_path, "ab")
        self._transport = make_transport(self.endpoint, self._raw_received)
        await self._transport.open()
        raw = self._mavsdk._mavsdk
        await self._mavsdk.add_any_connection("raw://")  # must exist before the subscription
        raw.subscribe_raw_bytes_to_be_sent(lambda data: self._threadsafe(self._raw_send, bytes(data)))

    def _tlog_write(self, packet: bytes) -> None:
        if self._tlog is not None:
            self._tlog.write(struct.pack(">Q", int(time.time() * 1e6)) + packet)

    def _raw_received(self, data: bytes, datagram: bool) -> None:
        parser = self._rx_parser
        if datagram and parser.buf_len() > 0:
            self.counters["bad_packets"] += 1
            parser.buf, parser.buf_index = bytearray(), 0
            parser.expected_length = 8
        from_vehicle = False
        for msg in parser.parse_buffer(data) or []:
            if msg.get_type() == "BAD_DATA":
                self.counters["bad_packets"] += 1
                continue
            self._tlog_write(bytes(msg.get_msgbuf()))
            if msg.get_srcSystem() != self.sysid:
                self.counters["wrong_sysid"] += 1
            elif msg.get_srcComponent() == 1:
                from_vehicle = True
        if from_vehicle and self._transport is not None:
            self._transport.adopt_peer()
        if self._mavsdk is not None:
            self._mavsdk._mavsdk.pass_received_raw_bytes(data)

    def _raw_send(self, data: bytes) -> None:
        if self._transport is None or not self._transport.write(data):
            self.counters["send_dropped"] += 1
            return
        self.counters["sent"] += 1
        if self._tlog is not None:
            for msg in self._tx_parser.parse_buffer(data) or []:
                if msg.get_type() != "BAD_DATA":
                    self._tlog_write(bytes(msg.get_msgbuf()))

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

    # ---------------------------------------------------------------- discovery and subscriptions
    async def _discover(self, timeout_s: float) -> None:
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

    def _subscribe(self) -> None:
        from mavsdk.plugins.action import Action
        from mavsdk.plugins.mavlink_direct import MavlinkDirect
        from mavsdk.plugins.offboard import Offboard
        from mavsdk.plugins.telemetry import Telemetry

        raw_system = self._system._system
        tel = Telemetry(raw_system)
        direct = MavlinkDirect(raw_system)
        self._plugins = {"telemetry": tel, "direct": direct, "offboard": Offboard(raw_system),
                         "action": Action(raw_system)}
        ts = self._threadsafe
        subs: list[tuple[Any, str, Callable[..., None]]] = [
            (tel, "position", lambda d, _u: ts(self._on_position, d)),
            (tel, "velocity_ned", lambda d, _u: ts(self._on_velocity, d)),
            (tel, "gps_info", lambda d, _u: ts(self._on_gps, d)),
            (tel, "battery", lambda d, _u: ts(self._on_battery, d)),
            (tel, "landed_state", lambda d, _u: ts(self._on_landed, d)),
            (tel, "heading", lambda d, _u: ts(self._on_heading, d)),
        ]
        for plugin, name, callback in subs:
            handle = getattr(plugin, f"subscribe_{name}")(callback)
            self._handles.append((_Unsub(plugin, f"unsubscribe_{name}"), handle))
        handle = direct.subscribe_message("", lambda m, _u: ts(self._on_direct, m))
        self._handles.append((_Unsub(direct, "unsubscribe_message"), handle))

    # callbacks, on the loop thread
    def _on_position(self, p: Any) -> None:
        now = self.clock.now()
        f = self._fields
        f.update(position_time_s=now, alt_amsl_m=p.absolute_altitude_m, relative_alt_m=p.relative_altitude_m)
        if self.position_filter.offer(p.latitude_deg, p.longitude_deg, f["vn_mps"], f["ve_mps"], now):
            f.update(lat_deg=p.latitude_deg, lon_deg=p.longitude_deg)
        else:  # a jump no copter flies: keep the last plausible position (plausibility.py)
            self.counters["implausible_positions"] += 1
        f.update(position_jump_since_s=self.position_filter.since_s, position_jump_m=self.position_filter.jump_m)
        if math.isfinite(p.absolute_altitude_m) and math.isfinite(p.relative_altitude_m):
            self.home_amsl_m = p.absolute_altitude_m - p.relative_altitude_m
        self.last_seen["GLOBAL_POSITION_INT"] = now
        self._waiters.offer("position")

    def _on_velocity(self, v: Any) -> None:
        self._fields.update(vn_mps=v.north_m_s, ve_mps=v.east_m_s, vd_mps=v.down_m_s)

    def _on_gps(self, g: Any) -> None:
        self._fields["gps_fix_type"] = int(g.fix_type)
        self.last_seen["GPS_RAW_INT"] = self.clock.now()

    def _on_battery(self, b: Any) -> None:
        f = self._fields
        if math.isfinite(b.remaining_percent):
            f["battery_remaining_pct"] = float(b.remaining_percent)
        if math.isfinite(b.voltage_v) and b.voltage_v > 0:
            f["battery_voltage_v"] = float(b.voltage_v)

    def _on_landed(self, state: Any) -> None:
        # LandedState: UNKNOWN 0, ON_GROUND 1, IN_AIR 2, TAKING_OFF 3, LANDING 4
        self._fields["in_air"] = None if int(state) == 0 else int(state) != 1

    def _on_heading(self, h: Any) -> None:
        if math.isfinite(h.heading_deg):
            self._heading_deg = float(h.heading_deg)

    def _on_direct(self, m: Any) -> None:
        if m.system_id != self.sysid:
            return
        self.counters["messages"] += 1
        name = m.message_name
        if m.component_id != 1 and not (name == "NAMED_VALUE_FLOAT" and m.component_id != OWN_COMPONENT):
            self.counters["other_component"] += 1
            return
        now = self.clock.now()
        self.last_seen[name] = now
        if name == "HEARTBEAT":
            fields = self._json(m.fields_json)
            flavour = modes.autopilot_flavour(int(fields.get("autopilot", -1)))
            if flavour is None:
                self.counters["other_component"] += 1
                return
        if m.component_id == 1:
            self._fields["autopilot_heard_s"] = now  # the link is alive: any message counts, not only HEARTBEAT
        if name == "HEARTBEAT":
            f = self._fields
            f["heartbeat_time_s"] = now
            f["autopilot"] = flavour
            f["mode"] = modes.mode_name(flavour, int(fields.get("custom_mode", 0)))
            f["armed"] = bool(int(fields.get("base_mode", 0)) & 128)
            self._waiters.offer("heartbeat")
        elif name in _HEALTH_MESSAGES:
            fields = self._json(m.fields_json)
            apply_health(self._fields, name, fields.get, now, self.flavour, self._chunks)
        if self.sensor.kind == "named_value" and name == "NAMED_VALUE_FLOAT":
            fields = self._json(m.fields_json)
            if str(fields.get("name", "")).rstrip("\x00") == self.sensor.name:
                self._sensor(fields.get("value"), now)
        elif name == self._sensor_msg:
            self._sensor(self._json(m.fields_json).get(self.sensor.field), now)

    def _json(self, text: str) -> dict[str, Any]:
        try:
            fields = json.loads(text)
        except ValueError:  # libmav writes NaN as nan, which is not JSON
            self.counters["bad_values"] += 1
            return {}
        return fields if isinstance(fields, dict) else {}

    def _sensor(self, value: Any, now: float) -> None:
        if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
            self._fields.update(sensor_value=float(value), sensor_time_s=now)
            self._waiters.offer("sensor")
        else:  # NaN/inf or a non-numeric field: not a reading (the sensor goes stale instead)
            self.counters["bad_values"] += 1

    # ---------------------------------------------------------------- commands
    def _require_system(self) -> None:
        if self._system is None:
            raise LinkError(f"not connected to system {self.sysid}: call wait_heartbeat() first")

    async def command_long(self, command: int, params: tuple[float, ...] = ()) -> int:
        """COMMAND_LONG through MavlinkDirect (MAVSDK retries); the MAV_RESULT, or -1 if no ACK came."""
        self._require_system()
        from mavsdk.plugins.mavlink_direct import MavlinkDirectResult, MavlinkMessage

        p = (tuple(float(x) for x in params) + (0.0,) * 7)[:7]
        fields = {"target_system": self.sysid, "target_component": 1, "command": int(command), "confirmation": 0}
        fields.update({f"param{i + 1}": v for i, v in enumerate(p)})
        text = json.dumps(fields)
        msg = MavlinkMessage("COMMAND_LONG", self.sysid, OWN_COMPONENT, self.sysid, 1, text)
        fut: asyncio.Future = asyncio.get_running_loop().create_future()

        def done(result: Any, ack: Any, _u: Any = None) -> None:
            self._threadsafe(lambda: fut.done() or fut.set_result((result, ack)))

        self._plugins["direct"].send_command_async(msg, done)
        result, ack = await self._timed(fut, self.command_timeout_s, f"command {modes.command_name(command)}")
        if result != MavlinkDirectResult.SUCCESS:
            return NO_ACK
        return int(json.loads(ack.fields_json).get("result", 4))

    async def _action(self, name: str, command: int, *args: Any) -> None:
        from mavsdk.plugins.action import ActionError

        action = self._plugins["action"]
        loop = asyncio.get_running_loop()
        try:
            await self._timed(loop.run_in_executor(None, lambda: getattr(action, name)(*args)),
                              self.command_timeout_s, f"action {name}")
        except ActionError as exc:
            raise CommandRejected(command, _mav_result_of(exc.result.name), f"mavsdk {name}: {exc.result.name}") from exc

    async def _confirm(self, predicate: Callable[[], bool], what: str) -> None:
        if predicate():
            return
        if await self._waiters.first(lambda e: e == "heartbeat" and predicate(), self.mode_confirm_timeout_s) is None:
            raise LinkError(f"{what} accepted but the HEARTBEAT still shows {self._fields['mode']}"
                            f"{' armed' if self._fields['armed'] else ' disarmed'} after "
                            f"{self.mode_confirm_timeout_s:g} s")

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

    def _request_data_stream(self, group: int, rate_hz: float) -> None:
        from mavsdk.plugins.mavlink_direct import MavlinkMessage

        text = json.dumps({"target_system": self.sysid, "target_component": 1, "req_stream_id": group,
                           "req_message_rate": max(1, int(round(rate_hz))), "start_stop": 1})
        self._plugins["direct"].send_message(
            MavlinkMessage("REQUEST_DATA_STREAM", self.sysid, OWN_COMPONENT, self.sysid, 1, text))

    def _offboard_setpoints(self) -> bool:
        """Whether setpoints go through MAVSDK Offboard (PX4, or forced) or as raw MavlinkDirect messages."""
        if self.setpoints == "offboard":
            return True
        if self.setpoints == "direct":
            return False
        return self.flavour == modes.PX4

    async def take_control(self) -> None:
        """PX4: Offboard.set_velocity_ned (the last setpoint, or zero), then Offboard.start (DO_SET_MODE
        [1, 6, 0]). ArduPilot: DO_SET_MODE GUIDED through MavlinkDirect, without Offboard, because MAVSDK's
        Offboard repeats the last setpoint at 20 Hz, which on ArduPilot cancels a GUIDED take-off and keeps
        GUID_TIMEOUT from ever braking a vehicle whose agent hangs. Confirmed by the HEARTBEAT."""
        self._require_system()
        if self.flavour is None:
            raise LinkError(f"cannot take control: no HEARTBEAT from system {self.sysid} yet")
        want = modes.control_mode(self.flavour)
        if modes.modes_match(self.flavour, want, self._fields["mode"]) and not self._offboard_setpoints():
            return
        self._offboard_yaw_deg = self._heading_deg
        if self._offboard_setpoints():
            from mavsdk.plugins.offboard import OffboardError, VelocityNedYaw

            offboard = self._plugins["offboard"]
            loop = asyncio.get_running_loop()
            try:
                offboard.set_velocity_ned(VelocityNedYaw(*self._setpoint, self._offboard_yaw_deg))
                await self._timed(loop.run_in_executor(None, offboard.start), self.command_timeout_s,
                                  "offboard start")
            except OffboardError as exc:
                raise CommandRejected(MAV_CMD_DO_SET_MODE, _mav_result_of(exc.result.name),
                                      f"mavsdk offboard start: {exc.result.name}") from exc
        else:
            result = await self.command_long(MAV_CMD_DO_SET_MODE, modes.do_set_mode_params(self.flavour, want))
            if result != MAV_RESULT_ACCEPTED:
                raise CommandRejected(MAV_CMD_DO_SET_MODE, result, f"mode {want}")
        await self._confirm(lambda: self._fields["mode"] == want, f"mode {want}")

    async def set_mode(self, mode: str) -> None:
        """LAND: Action.land; RTL: Action.return_to_launch; HOLD on PX4 and BRAKE: Action.hold
        (MAVSDK's hold is BRAKE on ArduPilot); GUIDED/OFFBOARD: take_control; others: DO_SET_MODE.
        Confirmed by the HEARTBEAT showing the mode."""
        self._require_system()
        flavour = self.flavour
        wanted = modes.normalise_mode(mode)
        try:
            modes.do_set_mode_params(flavour, wanted)  # validates the name for the flavour
        except ValueError as exc:
            raise LinkError(str(exc)) from exc
        if modes.modes_match(flavour, wanted, self._fields["mode"]):
            return
        if wanted in ("GUIDED", "OFFBOARD"):
            await self.take_control()
            return
        if wanted == "LAND":
            await self._action("land", MAV_CMD_NAV_LAND)
        elif wanted == "RTL":
            await self._action("return_to_launch", MAV_CMD_NAV_RETURN_TO_LAUNCH)
        elif wanted == "BRAKE" or (wanted in ("HOLD", "LOITER") and flavour == modes.PX4):
            await self._action("hold", MAV_CMD_DO_SET_MODE)
        else:
            result = await self.command_long(MAV_CMD_DO_SET_MODE, modes.do_set_mode_params(flavour, wanted))
            if result != MAV_RESULT_ACCEPTED:
                raise CommandRejected(MAV_CMD_DO_SET_MODE, result, f"mode {wanted}")
        await self._confirm(lambda: modes.modes_match(flavour, wanted, self._fields["mode"]), f"mode {wanted}")

    async def arm(self) -> None:
        """Action.arm, confirmed by the HEARTBEAT's armed flag."""
        self._require_system()
        await self._action("arm", MAV_CMD_COMPONENT_ARM_DISARM)
        await self._confirm(lambda: self._fields["armed"], "arm")

    async def disarm(self) -> None:
        """Action.disarm, confirmed by the HEARTBEAT's armed flag."""
        self._require_system()
        await self._action("disarm", MAV_CMD_COMPONENT_ARM_DISARM)
        await self._confirm(lambda: not self._fields["armed"], "disarm")

    async def takeoff(self, relative_alt_m: float) -> None:
        """Action.set_takeoff_altitude + Action.takeoff; returns when ACCEPTED (climb not awaited).

        ArduPilot: MAVSDK switches to GUIDED and sends NAV_TAKEOFF with param7 = relative_alt_m above
        home. PX4: MAVSDK sets the MIS_TAKEOFF_ALT parameter (PARAM_SET) and sends NAV_TAKEOFF with NaN
        parameters; PX4 then flies AUTO.TAKEOFF and leaves OFFBOARD, so on PX4 the agent may rather
        climb with velocity setpoints in OFFBOARD. (MavlinkDirect cannot carry NaN: its JSON has none.)
        """
        self._require_system()
        if not math.isfinite(relative_alt_m) or relative_alt_m <= 0:
            raise ValueError(f"relative_alt_m must be a positive number, got {relative_alt_m}")
        await self._action("set_takeoff_altitude", MAV_CMD_NAV_TAKEOFF, float(relative_alt_m))
        await self._action("takeoff", MAV_CMD_NAV_TAKEOFF)

    def send_velocity_ned(self, vn_mps: float, ve_mps: float, vd_mps: float) -> None:
        """PX4: Offboard.set_velocity_ned (sent at once; MAVSDK repeats it at 20 Hz while offboard is
        active; type_mask 2503, yaw held). ArduPilot: SET_POSITION_TARGET_LOCAL_NED through MavlinkDirect,
        frame LOCAL_NED, type_mask 3527, exactly as the pymavlink backend sends it."""
        for name, value in (("vn_mps", vn_mps), ("ve_mps", ve_mps), ("vd_mps", vd_mps)):
            if not math.isfinite(value) or abs(value) >= 1000.0:
                raise ValueError(f"{name} must be finite and below 1000 m/s, got {value}")
        self._setpoint = (float(vn_mps), float(ve_mps), float(vd_mps))
        if self._system is None:
            self.counters["send_dropped"] += 1
            return
        try:
            if self._offboard_setpoints():
                from mavsdk.plugins.offboard import VelocityNedYaw

                self._plugins["offboard"].set_velocity_ned(VelocityNedYaw(*self._setpoint, self._offboard_yaw_deg))
            else:
                from mavsdk.plugins.mavlink_direct import MavlinkMessage

                text = json.dumps({
                    "time_boot_ms": int((self.clock.now() - self._t0) * 1000.0) & 0xFFFFFFFF,
                    "target_system": self.sysid, "target_component": 1, "coordinate_frame": 1,
                    "type_mask": TYPE_MASK_VELOCITY, "x": 0.0, "y": 0.0, "z": 0.0,
                    "vx": self._setpoint[0], "vy": self._setpoint[1], "vz": self._setpoint[2],
                    "afx": 0.0, "afy": 0.0, "afz": 0.0, "yaw": 0.0, "yaw_rate": 0.0})
                self._plugins["direct"].send_message(MavlinkMessage(
                    "SET_POSITION_TARGET_LOCAL_NED", self.sysid, OWN_COMPONENT, self.sysid, 1, text))
            self.counters["setpoints"] += 1
        except Exception:  # OffboardError / MavlinkDirectError: the link is down; the agent's failsafes act
            self.counters["send_dropped"] += 1


_log_routed = False


def _route_mavsdk_log() -> None:
    """Send libmavsdk's own log lines (stderr by default) to the "mavsdk" Python logger instead."""
    global _log_routed
    if _log_routed:
        return
    from mavsdk.logging import LogLevel, log_subscribe

    logger = logging.getLogger("mavsdk")
    levels = {LogLevel.DEBUG: logging.DEBUG, LogLevel.INFO: logging.INFO,
              LogLevel.WARN: logging.WARNING, LogLevel.ERROR: logging.ERROR}

    def forward(level: Any, message: str, file: str | None, line: int) -> bool:
        logger.log(levels.get(level, logging.INFO), "%s (%s:%s)", message, file, line)
        return True

    log_subscribe(forward)
    _log_routed = True


class _Unsub:
    """Binds a plugin's unsubscribe_<name> so close() can release every subscription alike."""

    def __init__(self, plugin: Any, method: str) -> None:
        self._fn = getattr(plugin, method)

    def unsubscribe(self, handle: Any) -> None:
        self._fn(handle)
