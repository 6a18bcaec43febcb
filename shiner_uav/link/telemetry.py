"""What both backends ask the autopilot for, and how its health reports fill the vehicle state.

Streams: ArduPilot sends nothing but HEARTBEAT (and STATUSTEXT) until asked, per link; the
agent asks with MAV_CMD_SET_MESSAGE_INTERVAL and falls back to REQUEST_DATA_STREAM groups
(ArduPilot GCS_Common.cpp: EKF_STATUS_REPORT and SYSTEM_TIME are in EXTRA3, GPS_RAW_INT and
SYS_STATUS in EXTENDED_STATUS, GLOBAL_POSITION_INT in POSITION). PX4 streams by default and
answers SET_MESSAGE_INTERVAL.

`apply_health` decodes the messages that say whether the estimate is real (GPS_RAW_INT,
SYS_STATUS's pre-arm bit, EKF_STATUS_REPORT / ESTIMATOR_STATUS flags), STATUSTEXT and
SYSTEM_TIME, from a field getter, so the pymavlink objects and MAVSDK's JSON dicts share it.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any, Callable

from shiner_uav.link.base import (MAV_RESULT_ACCEPTED, NO_ACK, LinkError, clean_statustext, is_arming_text,
                                  is_failsafe_text)
from shiner_uav.link.modes import ARDUPILOT, PX4, result_name

log = logging.getLogger(__name__)

MAV_DATA_STREAM_EXTENDED_STATUS = 2
MAV_DATA_STREAM_POSITION = 6
MAV_DATA_STREAM_EXTRA3 = 12
MAV_DATA_STREAM_ALL = 0
MAV_SYS_STATUS_PREARM_CHECK = 0x10000000
MAV_CMD_SET_MESSAGE_INTERVAL = 511


@dataclass(frozen=True)
class Stream:
    """One message the agent asks for: id, REQUEST_DATA_STREAM group (None: no fallback), rate class."""

    name: str
    msg_id: int
    group: int | None
    fast: bool = False  # at the position rate (else the status rate)
    flavour: str | None = None  # only for this autopilot flavour


STREAMS: tuple[Stream, ...] = (
    Stream("GLOBAL_POSITION_INT", 33, MAV_DATA_STREAM_POSITION, fast=True),
    Stream("GPS_RAW_INT", 24, MAV_DATA_STREAM_EXTENDED_STATUS),
    Stream("SYS_STATUS", 1, MAV_DATA_STREAM_EXTENDED_STATUS),
    Stream("EXTENDED_SYS_STATE", 245, MAV_DATA_STREAM_EXTENDED_STATUS),
    Stream("BATTERY_STATUS", 147, MAV_DATA_STREAM_EXTRA3),
    Stream("SYSTEM_TIME", 2, MAV_DATA_STREAM_EXTRA3),
    Stream("EKF_STATUS_REPORT", 193, MAV_DATA_STREAM_EXTRA3, flavour=ARDUPILOT),
    Stream("ESTIMATOR_STATUS", 230, None, flavour=PX4),
)
REQUIRED_STREAMS = ("GLOBAL_POSITION_INT",)


def streams_for(flavour: str | None) -> list[Stream]:
    """The streams to request from an autopilot of this flavour."""
    return [s for s in STREAMS if s.flavour is None or s.flavour == flavour]


def check_rates(rate_hz: float, status_rate_hz: float | None) -> float:
    """Validate the two rates; returns the status rate (rate_hz when None)."""
    status = rate_hz if status_rate_hz is None else status_rate_hz
    for name, value in (("rate_hz", rate_hz), ("status_rate_hz", status)):
        if not (isinstance(value, (int, float)) and 0.0 < value <= 1000.0):
            raise ValueError(f"{name} must be in (0, 1000], got {value}")
    return float(status)


def is_reading(value: Any) -> bool:
    """Whether a decoded field is a real number (not NaN/inf, not a bool, not text)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _int(get: Callable[[str], Any], name: str) -> int | None:
    value = get(name)
    return int(value) if is_reading(value) else None


class StatustextChunks:
    """MAVLink 2 STATUSTEXT chunking (common.xml: a text over 50 bytes goes in chunks sharing a
    non-zero `id`, `chunk_seq` 0, 1, ...; the last one is shorter than 50 bytes). PX4 1.14 chunks
    "Arming denied: Resolve system health failures first" (51 bytes): without reassembly the
    agent's latest text would be "t". A lost chunk: the pieces received are kept, in order."""

    def __init__(self) -> None:
        self._id = 0
        self._parts: list[str] = []

    def offer(self, text: str, text_id: int, seq: int) -> str | None:
        """One chunk (already cleaned); the whole text when complete, else None."""
        if text_id != self._id or seq == 0:
            self._id, self._parts = text_id, []
        self._parts.append(text)
        if len(text) < 50:
            whole, self._id, self._parts = "".join(self._parts), 0, []
            return whole
        return None


def _chunk_text(get: Callable[[str], Any], chunks: StatustextChunks | None) -> str | None:
    """STATUSTEXT's text, reassembled from its chunks (None: more chunks to come)."""
    raw = get("text")
    if isinstance(raw, (bytes, bytearray)):
        raw = bytes(raw).split(b"\x00", 1)[0].decode("utf-8", errors="replace")
    piece = str(raw).split("\x00", 1)[0] if raw is not None else ""
    text_id, seq = get("id"), get("chunk_seq")
    if chunks is None or not isinstance(text_id, int) or isinstance(text_id, bool) or text_id == 0:
        return clean_statustext(piece)
    whole = chunks.offer(piece, text_id, seq if isinstance(seq, int) and not isinstance(seq, bool) else 0)
    return None if whole is None else clean_statustext(whole)


def apply_health(fields: dict[str, Any], mtype: str, get: Callable[[str], Any], now_s: float,
                 flavour: str | None, chunks: StatustextChunks | None = None) -> bool:
    """Update the VehicleState fields from one health-related message; True if it was one.

    get(name) returns the message's field (None if missing). Values outside their MAVLink
    type are ignored (never trusted, never fatal). chunks: the link's STATUSTEXT reassembly."""
    if mtype == "GPS_RAW_INT":
        fix = _int(get, "fix_type")
        if fix is None or not 0 <= fix <= 255:
            return True
        fields["gps_fix_type"] = fix
        sats = _int(get, "satellites_visible")
        fields["gps_satellites"] = sats if sats is not None and 0 <= sats < 255 else None
        fields["gps_time_s"] = now_s
    elif mtype == "SYS_STATUS":
        present = _int(get, "onboard_control_sensors_present")
        health = _int(get, "onboard_control_sensors_health")
        if present is not None and health is not None:
            fields["prearm_ok"] = (bool(health & MAV_SYS_STATUS_PREARM_CHECK)
                                   if present & MAV_SYS_STATUS_PREARM_CHECK else None)
            fields["sys_status_time_s"] = now_s
    elif mtype in ("EKF_STATUS_REPORT", "ESTIMATOR_STATUS"):
        # both share the bit meanings that matter (0x10 horizontal absolute position, 0x80
        # constant position mode); each flavour's agent listens to its own estimator only
        if (mtype == "EKF_STATUS_REPORT") != (flavour != PX4):
            return True
        flags = _int(get, "flags")
        if flags is not None and 0 <= flags <= 0xFFFF:
            fields["ekf_flags"] = flags
            fields["ekf_time_s"] = now_s
    elif mtype == "STATUSTEXT":
        text = _chunk_text(get, chunks)
        if text:
            fields["statustext"] = text
            fields["statustext_time_s"] = now_s
            if is_arming_text(text):
                fields["arming_text"] = text
                fields["arming_text_time_s"] = now_s
            elif is_failsafe_text(text):
                fields["failsafe_text"] = text
                fields["failsafe_text_time_s"] = now_s
    elif mtype == "SYSTEM_TIME":
        usec = _int(get, "time_unix_usec")
        # 0 until the autopilot knows the time (from GPS); anything before 2020 is not a real time
        if usec is not None and usec > 1_577_836_800 * 1_000_000:
            fields["system_time_unix_s"] = usec * 1e-6
            fields["system_time_rx_s"] = now_s
    else:
        return False
    return True


class StreamRequests:
    """request_streams for both backends. The backend provides: sysid, clock, flavour,
    stream_timeout_s, last_seen (message name -> receipt time), _sensor_msg (a message-kind
    sensor's message name or ""), _message_id(name), ``await command_long(cmd, params) -> result``
    and _request_data_stream(group, rate_hz)."""

    stream_method: str | None = None
    missing_streams: list[str] = []
    streams_requested_s: float | None = None

    def _stream_list(self) -> list[Stream]:
        out = streams_for(self.flavour)  # type: ignore[attr-defined]
        sensor = self._sensor_msg  # type: ignore[attr-defined]
        if sensor and sensor not in {st.name for st in out}:
            out.append(Stream(sensor, self._message_id(sensor), MAV_DATA_STREAM_ALL, fast=True))  # type: ignore[attr-defined]
        return out

    async def request_streams(self, rate_hz: float, status_rate_hz: float | None = None) -> None:
        """Ask for GLOBAL_POSITION_INT (and a message-kind sensor) at rate_hz and GPS_RAW_INT,
        SYS_STATUS, EXTENDED_SYS_STATE, BATTERY_STATUS, SYSTEM_TIME and the estimator's report
        (EKF_STATUS_REPORT / ESTIMATOR_STATUS) at status_rate_hz, with SET_MESSAGE_INTERVAL; where
        that is rejected or unanswered, REQUEST_DATA_STREAM for the group instead. Then wait up to
        stream_timeout_s for them: LinkError naming the missing ones if position (or a
        message-kind sensor) never came."""
        status_rate_hz = check_rates(rate_hz, status_rate_hz)
        fallback: dict[int, float] = {}
        interval_ok = True
        streams = self._stream_list()
        for st in streams:
            rate = rate_hz if st.fast else status_rate_hz
            if interval_ok:
                result = await self.command_long(MAV_CMD_SET_MESSAGE_INTERVAL,  # type: ignore[attr-defined]
                                                 (st.msg_id, 1e6 / rate, 0, 0, 0, 0, 0))
                if result == NO_ACK:
                    interval_ok = False  # the vehicle does not know SET_MESSAGE_INTERVAL: stop asking
                if result == MAV_RESULT_ACCEPTED:
                    continue
                log.info("SET_MESSAGE_INTERVAL %s: %s; falling back to REQUEST_DATA_STREAM", st.name, result_name(result))
            if st.group is not None:
                fallback[st.group] = max(fallback.get(st.group, 0.0), rate)
        self.stream_method = "REQUEST_DATA_STREAM" if fallback else "SET_MESSAGE_INTERVAL"
        for group, rate in sorted(fallback.items()):
            self._request_data_stream(group, rate)  # type: ignore[attr-defined]
        self.streams_requested_s = self.clock.now()  # type: ignore[attr-defined]
        await self._check_streams([st.name for st in streams])

    async def _check_streams(self, names: list[str]) -> None:
        clock, last_seen = self.clock, self.last_seen  # type: ignore[attr-defined]
        sensor = self._sensor_msg  # type: ignore[attr-defined]
        required = list(REQUIRED_STREAMS) + ([sensor] if sensor else [])
        start = clock.now()
        deadline = start + self.stream_timeout_s  # type: ignore[attr-defined]
        while True:
            missing = [n for n in names if last_seen.get(n, -math.inf) < start - 2.0]
            if not missing or clock.now() >= deadline:
                break
            await clock.sleep(0.05)
        self.missing_streams = missing
        if any(n in missing for n in required):
            raise LinkError(f"no {', '.join(missing)} from system {self.sysid} within "  # type: ignore[attr-defined]
                            f"{self.stream_timeout_s:g} s after requesting streams ({self.stream_method})")  # type: ignore[attr-defined]
        if missing:
            log.warning("system %d does not send %s", self.sysid, ", ".join(missing))  # type: ignore[attr-defined]
