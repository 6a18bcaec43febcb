"""VehicleLink over pymavlink's MAVLink 2 codec, on asyncio transports (the default backend).

Everything runs on the event loop thread: the transport hands bytes to ``_on_data`` as they
arrive (no polling, no reader thread), the codec decodes them (about 20 us a message), and
the state, the counters and any waiting command are updated at once.
"""

from __future__ import annotations

import asyncio
import logging
import math
import os
import struct
import time
from pathlib import Path
from typing import Any, Callable

os.environ.setdefault("MAVLINK20", "1")  # for any mavutil user in this process: MAVLink 2

from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402

from shiner_uav.clock import Clock  # noqa: E402
from shiner_uav.link import modes  # noqa: E402
from shiner_uav.link.waiters import Waiters
from shiner_uav.link.base import CommandRejected, LinkError, LinkResources, SensorSpec, VehicleState  # noqa: E402
from shiner_uav.link.connstr import Endpoint, parse_connection  # noqa: E402
from shiner_uav.link.plausibility import PositionFilter
from shiner_uav.link.telemetry import StatustextChunks, StreamRequests, apply_health  # noqa: E402
from shiner_uav.link.transport import Transport, make_transport  # noqa: E402

log = logging.getLogger(__name__)

OWN_COMPONENT = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
AUTOPILOT_COMPONENT = 1
TYPE_MASK_VELOCITY = 3527  # 0x0DC7: use vx, vy, vz only (no position, accel, yaw, yaw rate)
HEARTBEAT_PERIOD_S = 1.0
MAV_RESULT_ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED
MAV_RESULT_IN_PROGRESS = mavlink2.MAV_RESULT_IN_PROGRESS
NO_ACK = -1

_LANDED_IN_AIR = {
    mavlink2.MAV_LANDED_STATE_ON_GROUND: False,
    mavlink2.MAV_LANDED_STATE_IN_AIR: True,
    mavlink2.MAV_LANDED_STATE_TAKEOFF: True,
    mavlink2.MAV_LANDED_STATE_LANDING: True,
}


def message_id(name: str) -> int:
    """MAVLink message id of a message name; LinkError naming it if the dialect lacks it."""
    msg_id = getattr(mavlink2, f"MAVLINK_MSG_ID_{name.upper()}", None)
    if msg_id is None:
        raise LinkError(f"unknown MAVLink message {name!r}")
    return int(msg_id)


def load_signing_key(path: str | Path) -> bytes:
    """A 32-byte MAVLink 2 signing key from a file: 64 hex digits, 32 raw bytes, or a passphrase (SHA-256)."""
    import hashlib

    data = Path(path).read_bytes()
    text = data.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(data) == 32:
        return data
    if not text:
        raise LinkError(f"signing key file {path} is empty")
    return hashlib.sha256(text).digest()


class _Sink:
    """File-like object pymavlink's MAVLink.send() writes packed packets into."""

    def __init__(self, write: Callable[[bytes], None]) -> None:
        self.write = write


class PymavlinkLink(StreamRequests, LinkResources):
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
            if len(signing_key) != 32:
                raise LinkError(f"signing key must be 32 bytes, got {len(signing_key)}")
            self.mav.signing.secret_key = bytes(signing_key)
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = link_id
            self.mav.signing.timestamp = int((max(time.time(), 1420070400) - 1420070400) * 100_000)
            if allow_unsigned:
                self.mav.signing.allow_unsigned_callback = lambda _mav, _msg_id: True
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

    @property
    def flavour(self) -> str | None:
        return self._fields["autopilot"]

    # ---------------------------------------------------------------- lifecycle
    async def open(self) -> None:
        """Open the transport and the tlog, start the 1 Hz HEARTBEAT."""
        if self._transport is not None:
            return
        self._command_lock = asyncio.Lock()
        if self.tlog_path is not None:
            self.tlog_path.parent.mkdir(parents=True, exist_ok=True)
            self._tlog = open(self.tlog_path, "ab")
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
        self._log_packet(data)

    def _log_packet(self, data: bytes) -> None:
        if self._tlog is not None:
            self._tlog.write(struct.pack(">Q", int(time.time() * 1e6)) + bytes(data))

    def _send(self, msg: Any) -> None:
        self.mav.send(msg)

    def time_boot_ms(self) -> int:
        """Milliseconds since open() on the link clock (wraps at 2**32)."""
        return int((self.clock.now() - self._t0) * 1000.0) & 0xFFFFFFFF

    def send_velocity_ned(self, vn_mps: float, ve_mps: float, vd_mps: float) -> None:
        """SET_POSITION_TARGET_LOCAL_NED, frame LOCAL_NED, velocity only (type_mask 3527), to (sysid, 1)."""
        for name, value in (("vn_mps", vn_mps), ("ve_mps", ve_mps), ("vd_mps", vd_mps)):
            if not math.isfinite(value) or abs(value) >= 1000.0:
                raise ValueError(f"{name} must be finite and below 1000 m/s, got {value}")
        self._send(mavlink2.MAVLink_set_position_target_local_ned_message(
            self.time_boot_ms(), self.sysid, AUTOPILOT_COMPONENT, mavlink2.MAV_FRAME_LOCAL_NED,
            TYPE_MASK_VELOCITY, 0.0, 0.0, 0.0, float(vn_mps), float(ve_mps), float(vd_mps),
            0.0, 0.0, 0.0, 0.0, 0.0))
        self.counters["setpoints"] += 1

    # ---------------------------------------------------------------- input
    def _on_data(self, data: bytes, datagram: bool) -> None:
        mav = self.mav
        if datagram and mav.buf_len() > 0:
            # a datagram holds whole packets: a tail left by the last one was garbage
            self.counters["bad_packets"] += 1
            mav.buf = bytearray()
            mav.buf_index = 0
            mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
        try:
            msgs = mav.parse_buffer(data)
        except Exception:  # robust parsing should never raise; a codec bug must not kill the link
            self.counters["bad_packets"] += 1
            mav.buf = bytearray()
            mav.buf_index = 0
            return
        if msgs:
            from_vehicle = False
            for msg in msgs:
                from_vehicle |= self._handle(msg)
            if from_vehicle and self._transport is not None:
                self._transport.adopt_peer()

    def _handle(self, msg: Any) -> bool:
        """Decode one message into the state; True if it came from the vehicle (sysid, 1)."""
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self.counters["bad_packets"] += 1
            return False
        self.counters["messages"] += 1
        if self._tlog is not None:
            self._log_packet(msg.get_msgbuf())
        for tap in self.taps:
            tap(msg)
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        if src_sys != self.sysid:
            self.counters["wrong_sysid"] += 1
            return False
        if src_comp != AUTOPILOT_COMPONENT:
            if not (mtype == "NAMED_VALUE_FLOAT" and src_comp != OWN_COMPONENT):
                self.counters["other_component"] += 1
                return False
        now = self.clock.now()
        self.last_seen[mtype] = now
        f = self._fields
        self._snapshot = None  # every message from the vehicle updates some field
        if mtype == "HEARTBEAT":
            flavour = modes.autopilot_flavour(msg.autopilot)
            if flavour is None:  # a GCS or companion reusing the vehicle's sysid and component
                self.counters["other_component"] += 1
                return False
        if src_comp == AUTOPILOT_COMPONENT:
            f["autopilot_heard_s"] = now  # the link is alive: any message counts, not only HEARTBEAT
        if mtype == "HEARTBEAT":
            f["heartbeat_time_s"] = now
            f["autopilot"] = flavour
            self._custom_mode = msg.custom_mode
            f["mode"] = modes.mode_name(flavour, msg.custom_mode)
            f["armed"] = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
        elif mtype == "GLOBAL_POSITION_INT":
            f["position_time_s"] = now
            lat, lon, vn, ve = msg.lat * 1e-7, msg.lon * 1e-7, msg.vx * 0.01, msg.vy * 0.01
            if self.position_filter.offer(lat, lon, vn, ve, now):
                f["lat_deg"], f["lon_deg"] = lat, lon
            else:  # a jump no copter flies: keep the last plausible position (plausibility.py)
                self.counters["implausible_positions"] += 1
            f["position_jump_since_s"] = self.position_filter.since_s
            f["position_jump_m"] = self.position_filter.jump_m
            f["alt_amsl_m"] = msg.alt * 1e-3
            f["relative_alt_m"] = msg.relative_alt * 1e-3
            f["vn_mps"] = vn
            f["ve_mps"] = ve
            f["vd_mps"] = msg.vz * 0.01
            self.home_amsl_m = (msg.alt - msg.relative_alt) * 1e-3
        elif mtype == "SYS_STATUS":
            apply_health(f, mtype, lambda name: getattr(msg, name, None), now, self.flavour)
            if msg.battery_remaining >= 0:
                f["battery_remaining_pct"] = float(msg.battery_remaining)
            if msg.voltage_battery != 0xFFFF:
                f["battery_voltage_v"] = msg.voltage_battery * 1e-3
        elif mtype == "BATTERY_STATUS":
            if msg.id == 0:
                if msg.battery_remaining >= 0:
                    f["battery_remaining_pct"] = float(msg.battery_remaining)
                cells = [v for v in msg.voltages if v != 0xFFFF]
                if cells and "SYS_STATUS" not in self.last_seen:
                    f["battery_voltage_v"] = sum(cells) * 1e-3
        elif mtype == "EXTENDED_SYS_STATE":
            f["in_air"] = _LANDED_IN_AIR.get(msg.landed_state)
        elif mtype == "HOME_POSITION":
            self.home_amsl_m = msg.altitude * 1e-3
        else:
            apply_health(f, mtype, lambda name: getattr(msg, name, None), now, self.flavour, self._chunks)
        if self.sensor.kind == "named_value":
            if mtype == "NAMED_VALUE_FLOAT" and msg.name == self.sensor.name:
                self._sensor(msg.value, now)
        elif mtype == self._sensor_msg:
            self._sensor(getattr(msg, self.sensor.field, None), now)
        if mtype == "COMMAND_ACK" and not self._ack_for_us(msg):
            self.counters["ack_not_for_us"] += 1
        elif self._waiters:
            self._waiters.offer(msg)
        return src_comp == AUTOPILOT_COMPONENT

    def _sensor(self, value: Any, now: float) -> None:
        if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
            self._fields["sensor_value"] = float(value)
            self._fields["sensor_time_s"] = now
            self._snapshot = None
        else:  # NaN/inf or a non-numeric field: not a reading (the sensor goes stale instead)
            self.counters["bad_values"] += 1

    def _ack_for_us(self, msg: Any) -> bool:
        # old firmware leaves the target fields 0 (MAVLink 1 ACKs have none)
        return msg.target_system in (0, self.sysid) and msg.target_component in (0, OWN_COMPONENT)

    # ---------------------------------------------------------------- commands
    async def command_long(self, command: int, params: tuple[float, ...] = ()) -> int:
        """Send COMMAND_LONG to (sysid, 1) with retries; the MAV_RESULT of the ACK, or -1 if none came."""
        if self._transport is None:
            raise LinkError("link is not open")
        p = (tuple(float(x) for x in params) + (0.0,) * 7)[:7]
        assert self._command_lock is not None
        async with self._command_lock:
            for attempt in range(self.command_retries + 1):
                def is_ack(m: Any) -> bool:
                    return m.get_type() == "COMMAND_ACK" and m.command == command

                waiting = asyncio.ensure_future(self._waiters.first(is_ack, self.command_timeout_s))
                await asyncio.sleep(0)  # the waiter is registered before the command goes out
                self._send(mavlink2.MAVLink_command_long_message(
                    self.sysid, AUTOPILOT_COMPONENT, command, min(attempt, 255), *p))
                ack = await waiting
                # IN_PROGRESS: the final ACK follows; keep waiting without resending
                extra = 0
                while ack is not None and ack.result == MAV_RESULT_IN_PROGRESS and extra < 20:
                    extra += 1
                    ack = await self._waiters.first(is_ack, max(self.command_timeout_s, 1.0))
                if ack is not None:
                    return int(ack.result)
            return NO_ACK

    async def command(self, command: int, params: tuple[float, ...] = ()) -> None:
        """command_long that raises CommandRejected unless the result is ACCEPTED."""
        result = await self.command_long(command, params)
        if result != MAV_RESULT_ACCEPTED:
            raise CommandRejected(command, result)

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

    def _request_data_stream(self, group: int, rate_hz: float) -> None:
        self._send(mavlink2.MAVLink_request_data_stream_message(
            self.sysid, AUTOPILOT_COMPONENT, group, max(1, int(round(rate_hz))), 1))

    async def set_mode(self, mode: str) -> None:
        """DO_SET_MODE for the flavour's number of the mode, confirmed by a HEARTBEAT showing it."""
        flavour = self.flavour
        try:
            params = modes.do_set_mode_params(flavour, mode)
        except ValueError as exc:
            raise LinkError(str(exc)) from exc
        if modes.modes_match(flavour, mode, self._fields["mode"]):
            return
        result = await self.command_long(mavlink2.MAV_CMD_DO_SET_MODE, params)
        if result not in (MAV_RESULT_ACCEPTED, NO_ACK):
            raise CommandRejected(mavlink2.MAV_CMD_DO_SET_MODE, result, f"mode {modes.normalise_mode(mode)}")
        msg = await self._waiters.first(
            lambda m: m.get_type() == "HEARTBEAT" and modes.modes_match(flavour, mode, self._fields["mode"]),
            self.mode_confirm_timeout_s)
        if msg is None:
            if result == NO_ACK:
                raise CommandRejected(mavlink2.MAV_CMD_DO_SET_MODE, NO_ACK, f"mode {modes.normalise_mode(mode)}")
            raise LinkError(f"mode {modes.normalise_mode(mode)} accepted but the HEARTBEAT still shows "
                            f"{self._fields['mode']} after {self.mode_confirm_timeout_s:g} s")

    async def take_control(self) -> None:
        """ArduPilot: GUIDED. PX4: OFFBOARD (DO_SET_MODE [1, 6, 0]); the caller must have streamed
        velocity setpoints faster than 2 Hz for more than 1 s first."""
        if self.flavour is None:
            raise LinkError(f"cannot take control: no HEARTBEAT from system {self.sysid} yet")
        await self.set_mode(modes.control_mode(self.flavour))

    async def _arm_disarm(self, arm: bool) -> None:
        await self.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, (1.0 if arm else 0.0,))
        if self._fields["armed"] == arm:
            return
        msg = await self._waiters.first(
            lambda m: m.get_type() == "HEARTBEAT" and self._fields["armed"] == arm, self.mode_confirm_timeout_s)
        if msg is None:
            raise LinkError(f"{'arm' if arm else 'disarm'} accepted but the HEARTBEAT does not show it after "
                            f"{self.mode_confirm_timeout_s:g} s")

    async def arm(self) -> None:
        """COMPONENT_ARM_DISARM 1, confirmed by the HEARTBEAT's armed flag."""
        await self._arm_disarm(True)

    async def disarm(self) -> None:
        """COMPONENT_ARM_DISARM 0, confirmed by the HEARTBEAT's armed flag."""
        await self._arm_disarm(False)

    async def takeoff(self, relative_alt_m: float) -> None:
        """MAV_CMD_NAV_TAKEOFF to relative_alt_m above home; returns when ACCEPTED (climb not awaited).

        ArduPilot (GUIDED, armed): param7 is the altitude above home. PX4: param7 is AMSL, so home
        AMSL (GLOBAL_POSITION_INT alt - relative_alt) + relative_alt_m; PX4 then flies AUTO.TAKEOFF and
        leaves OFFBOARD, so on PX4 the agent may rather climb with velocity setpoints in OFFBOARD.
        """
        if not math.isfinite(relative_alt_m) or relative_alt_m <= 0:
            raise ValueError(f"relative_alt_m must be a positive number, got {relative_alt_m}")
        nan = float("nan")
        if self.flavour == modes.PX4:
            if self.home_amsl_m is None:
                raise LinkError("PX4 take-off needs the home altitude: no GLOBAL_POSITION_INT yet")
            params = (nan, 0.0, 0.0, nan, nan, nan, self.home_amsl_m + relative_alt_m)
        else:
            params = (0.0, 0.0, 0.0, nan, 0.0, 0.0, float(relative_alt_m))
        await self.command(mavlink2.MAV_CMD_NAV_TAKEOFF, params)
