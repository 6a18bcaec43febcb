"""The one vehicle interface the agent uses, shared by both MAVLink backends.

Positions are WGS-84 (degrees, metres AMSL); velocities NED in m/s; every
``*_time_s`` is the link clock's ``now()`` at receipt (monotonic seconds).
"""

from __future__ import annotations

import math
import struct
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

if TYPE_CHECKING:
    from shiner_uav.clock import Clock
    from shiner_uav.link.plausibility import PositionFilter
    from shiner_uav.link.telemetry import StatustextChunks
    from shiner_uav.link.waiters import Waiters

OWN_COMPONENT = 191  # MAV_COMP_ID_ONBOARD_COMPUTER: both backends speak as the companion computer
AUTOPILOT_COMPONENT = 1
HEARTBEAT_PERIOD_S = 1.0
MAV_RESULT_ACCEPTED = 0
NO_ACK = -1  # command_long's result when no COMMAND_ACK came
TYPE_MASK_VELOCITY = 3527  # 0x0DC7: use vx, vy, vz only (no position, accel, yaw, yaw rate)


class LinkError(Exception):
    """Transport or connection problem (no heartbeat, streams missing, socket error)."""


class CommandRejected(LinkError):
    """The autopilot answered a command with a result other than ACCEPTED (or never answered)."""

    def __init__(self, command: int, result: int, detail: str = "") -> None:
        self.command = int(command)
        self.result = int(result)
        self.detail = detail
        super().__init__(self._text())

    def _text(self) -> str:
        from shiner_uav.link.modes import command_name, result_name

        text = (f"command {command_name(self.command)} ({self.command}) rejected: "
                f"{result_name(self.result)} ({self.result})")
        return f"{text}: {self.detail}" if self.detail else text


@dataclass(frozen=True)
class SensorSpec:
    """Where the sensor value comes from on the MAVLink side.

    kind "named_value": NAMED_VALUE_FLOAT whose name is ``name``;
    kind "message": the numeric ``field`` of message ``message`` (e.g. SCALED_PRESSURE.temperature).
    """

    kind: str = "named_value"
    name: str = "LIGHT"
    message: str = ""
    field: str = ""

    def __post_init__(self) -> None:
        if self.kind not in ("named_value", "message"):
            raise ValueError(f"sensor kind must be 'named_value' or 'message', got {self.kind!r}")
        if self.kind == "named_value" and not (1 <= len(self.name) <= 10):
            raise ValueError(f"sensor name must be 1-10 characters (NAMED_VALUE_FLOAT), got {self.name!r}")
        if self.kind == "message" and (not self.message or not self.field):
            raise ValueError("sensor kind 'message' needs both message and field")


@dataclass(frozen=True)
class VehicleState:
    """Latest snapshot of the vehicle as heard over the link."""

    heartbeat_time_s: float | None = None
    autopilot_heard_s: float | None = None  # receipt of the last message of any kind from the autopilot (sysid, 1)
    autopilot: str | None = None  # "ardupilot" | "px4"
    mode: str = "UNKNOWN"  # "GUIDED","OFFBOARD","LOITER","HOLD","LAND","RTL",... or "UNKNOWN(<custom_mode>)"
    armed: bool = False
    in_air: bool | None = None  # from EXTENDED_SYS_STATE.landed_state; None until heard
    gps_fix_type: int = 0
    gps_satellites: int | None = None  # GPS_RAW_INT.satellites_visible; None if unknown (255)
    gps_time_s: float | None = None  # receipt of the last GPS_RAW_INT
    ekf_flags: int | None = None  # EKF_STATUS_REPORT (ArduPilot) / ESTIMATOR_STATUS (PX4) flags
    ekf_time_s: float | None = None
    prearm_ok: bool | None = None  # SYS_STATUS MAV_SYS_STATUS_PREARM_CHECK health; None if not reported
    sys_status_time_s: float | None = None
    statustext: str = ""  # the autopilot's latest STATUSTEXT
    statustext_time_s: float | None = None
    arming_text: str = ""  # its latest STATUSTEXT about arming ("PreArm: ...", "Arm: ...", "Arming denied ...")
    arming_text_time_s: float | None = None
    failsafe_text: str = ""  # its latest STATUSTEXT announcing a failsafe of its own ("EKF variance", "Failsafe ...")
    failsafe_text_time_s: float | None = None
    system_time_unix_s: float | None = None  # SYSTEM_TIME.time_unix_usec (GPS time); None while 0
    system_time_rx_s: float | None = None  # receipt of that SYSTEM_TIME
    position_time_s: float | None = None
    position_jump_since_s: float | None = None  # own position reports implausible since (plausibility.py)
    position_jump_m: float | None = None  # how far the last implausible report was from where it should be
    lat_deg: float = float("nan")
    lon_deg: float = float("nan")
    alt_amsl_m: float = float("nan")
    relative_alt_m: float = float("nan")
    vn_mps: float = 0.0
    ve_mps: float = 0.0
    vd_mps: float = 0.0
    battery_remaining_pct: float | None = None
    battery_voltage_v: float | None = None
    sensor_value: float | None = None
    sensor_time_s: float | None = None


@runtime_checkable
class VehicleLink(Protocol):
    """Both backends: PymavlinkLink(conn_str, sysid, clock, sensor, tlog_path=None), MavsdkLink(...)."""

    counters: dict[str, int]  # e.g. "bad_packets", "wrong_sysid", "messages"

    async def open(self) -> None:
        """Transport up; own HEARTBEAT at 1 Hz as (sysid, compid 191, MAV_TYPE_ONBOARD_CONTROLLER)."""

    async def wait_heartbeat(self, timeout_s: float) -> None:
        """Return once a HEARTBEAT from (sysid, 1) is heard; LinkError after timeout_s."""

    async def request_streams(self, rate_hz: float, status_rate_hz: float | None = None) -> None:
        """SET_MESSAGE_INTERVAL for what the agent needs (REQUEST_DATA_STREAM fallback); check position arrives.

        Position (and a message-kind sensor) at rate_hz; GPS, SYS_STATUS, the estimator's report
        (EKF_STATUS_REPORT on ArduPilot, ESTIMATOR_STATUS on PX4), SYSTEM_TIME, battery and
        landed state at status_rate_hz (default rate_hz). STATUSTEXT comes unasked."""

    def state(self) -> VehicleState:
        """The latest snapshot (cheap, no I/O)."""

    async def take_control(self) -> None:
        """ArduPilot: mode GUIDED. PX4: mode OFFBOARD (caller streamed setpoints >2 Hz for >1 s first)."""

    async def set_mode(self, mode: str) -> None:
        """"LAND","RTL","LOITER"/"HOLD","BRAKE","GUIDED","OFFBOARD"; confirmed by the HEARTBEAT."""

    async def arm(self) -> None: ...

    async def disarm(self) -> None: ...

    async def takeoff(self, relative_alt_m: float) -> None:
        """Take off to relative_alt_m above home (the command is accepted; the climb is not awaited)."""

    def send_velocity_ned(self, vn_mps: float, ve_mps: float, vd_mps: float) -> None:
        """SET_POSITION_TARGET_LOCAL_NED, frame LOCAL_NED, type_mask velocity only (3527)."""

    async def close(self) -> None: ...


ARMING_TEXT_PREFIXES = ("prearm", "arm:", "arming denied", "preflight fail", "arming:")
"""STATUSTEXT openings that explain a refused arm (ArduPilot "PreArm:"/"Arm:", PX4 1.14 "Preflight Fail:",
"Arming denied: ...")."""


def is_arming_text(text: str) -> bool:
    """Whether a STATUSTEXT explains an arming refusal."""
    low = text.strip().lower()
    return low.startswith(ARMING_TEXT_PREFIXES) or "arming denied" in low or "prearm" in low


FAILSAFE_TEXT_MARKS = ("failsafe", "ekf variance", "fence breach", "geofence", "battery level", "battery 1 is")
"""STATUSTEXT wordings of an autopilot's own failsafe: ArduCopter "EKF variance" (ekf_check.cpp), "GCS Failsafe",
"Fence Breached: ...", "Battery 1 is low ..."; PX4 1.14 "Failsafe activated: ...", "Geofence violated",
"Low battery level!"."""


def is_failsafe_text(text: str) -> bool:
    """Whether a STATUSTEXT announces one of the autopilot's own failsafes."""
    low = text.strip().lower()
    return any(mark in low for mark in FAILSAFE_TEXT_MARKS)


def clean_statustext(raw: object) -> str:
    """STATUSTEXT.text as a printable one-line string (NUL padding and control characters removed)."""
    if isinstance(raw, (bytes, bytearray)):
        raw = bytes(raw).decode("utf-8", errors="replace")
    text = str(raw).split("\x00", 1)[0]
    return "".join(ch if ch.isprintable() else " " for ch in text).strip()[:120]


def check_velocity_ned(vn_mps: float, ve_mps: float, vd_mps: float) -> None:
    """ValueError naming the component unless each velocity is finite and below 1000 m/s."""
    for name, value in (("vn_mps", vn_mps), ("ve_mps", ve_mps), ("vd_mps", vd_mps)):
        if not math.isfinite(value) or abs(value) >= 1000.0:
            raise ValueError(f"{name} must be finite and below 1000 m/s, got {value}")


class LinkAttributes:
    """What each backend's __init__ sets and its mixins (decoding, commands, the raw channel) read."""

    sysid: int
    clock: Clock
    sensor: SensorSpec
    counters: dict[str, int]
    position_filter: PositionFilter
    last_seen: dict[str, float]  # message name -> receipt time on the link clock
    home_amsl_m: float | None
    command_timeout_s: float
    mode_confirm_timeout_s: float
    _fields: dict[str, Any]  # the VehicleState fields, updated in place
    _waiters: Waiters
    _chunks: StatustextChunks
    _sensor_msg: str  # a message-kind sensor's message name, or ""
    _transport: Any
    _tlog: Any

    @property
    def flavour(self) -> str | None:
        """The autopilot flavour from the vehicle's HEARTBEAT ("ardupilot" | "px4"), None before one."""
        return self._fields["autopilot"]


class LinkResources(LinkAttributes):
    """What both backends hold and release alike: transport, tlog, waiters; `async with` support."""

    tlog_path: Path | None

    def _open_tlog(self) -> None:
        """Open the tlog for appending (its folder made), if one was asked for."""
        if self.tlog_path is not None:
            self.tlog_path.parent.mkdir(parents=True, exist_ok=True)
            self._tlog = open(self.tlog_path, "ab")

    def _tlog_write(self, packet: bytes) -> None:
        """One packet into the tlog after its receipt time (8 bytes, big-endian microseconds since
        the Unix epoch: the .tlog layout MAVProxy and Mission Planner read)."""
        if self._tlog is not None:
            self._tlog.write(struct.pack(">Q", int(time.time() * 1e6)) + bytes(packet))

    async def _release_io(self) -> None:
        """Close the transport and the tlog, and wake every waiter (the link is closing)."""
        if self._transport is not None:
            await self._transport.close()
            self._transport = None
        if self._tlog is not None:
            self._tlog.close()
            self._tlog = None
        self._waiters.cancel_all()

    @property
    def transport_counters(self) -> dict[str, int]:
        """The byte transport's own counters (serial: errors, reopens, partial writes), if it keeps any."""
        return dict(getattr(self._transport, "counters", None) or {})

    async def __aenter__(self):
        await self.open()  # type: ignore[attr-defined]
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()  # type: ignore[attr-defined]
