"""What a bench check asks of a PymavlinkLink beyond the agent's interface: parameters, the rate
each message arrives at, and who else is on the link. Everything works through the link's `taps`
(every decoded message, from any sender) and its codec; nothing here changes what the agent does.

Parameters: PARAM_REQUEST_READ by name, answered by PARAM_VALUE (MAVLink common.xml). ArduPilot
sends every value as a float; PX4 packs integer types bit for bit into the float field
(MAV_PARAM_TYPE INT8..INT32; PX4 src/modules/mavlink/mavlink_parameters.cpp), so those are unpacked.
"""

from __future__ import annotations

import asyncio
import struct
import time
from collections import defaultdict
from typing import Any

AUTOPILOT_COMPONENT = 1
MAV_PARAM_TYPE_INTS = (1, 2, 3, 4, 5, 6)  # UINT8 .. INT32 (UINT64/INT64 are not sent by either)
_INT_FORMATS = {1: "<B3x", 2: "<b3x", 3: "<H2x", 4: "<h2x", 5: "<I", 6: "<i"}


def param_value(raw: float, param_type: int, bytewise: bool) -> float:
    """A PARAM_VALUE's number: as sent (ArduPilot), or an integer unpacked from the float's bits (PX4)."""
    if bytewise and param_type in MAV_PARAM_TYPE_INTS:
        return float(struct.unpack(_INT_FORMATS[param_type], struct.pack("<f", raw))[0])
    return float(raw)


def _text(raw: Any) -> str:
    if isinstance(raw, (bytes, bytearray)):
        raw = bytes(raw).decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0]


async def read_params(link: Any, names: list[str], *, timeout_s: float = 0.6, retries: int = 3) -> dict[str, float | None]:
    """Each named parameter of the vehicle (None: no answer after `retries` requests)."""
    wanted = {name.upper() for name in names}
    got: dict[str, float] = {}
    bytewise = link.state().autopilot == "px4"
    events: dict[str, asyncio.Event] = {name: asyncio.Event() for name in wanted}

    def tap(msg: Any) -> None:
        if msg.get_type() != "PARAM_VALUE" or msg.get_srcSystem() != link.sysid:
            return
        name = _text(msg.param_id).upper()
        if name in wanted and name not in got:
            got[name] = param_value(msg.param_value, msg.param_type, bytewise)
            events[name].set()

    link.taps.append(tap)
    try:
        for name in sorted(wanted):
            for _ in range(retries):
                link.mav.param_request_read_send(link.sysid, AUTOPILOT_COMPONENT, name.encode("ascii"), -1)
                try:
                    await asyncio.wait_for(events[name].wait(), timeout_s)
                    break
                except asyncio.TimeoutError:
                    continue
    finally:
        link.taps.remove(tap)
    return {name: got.get(name) for name in sorted(wanted)}


class MessageLog:
    """Counts every message from the vehicle (sysid, component 1) by type, keeps the signed flag and
    notes HEARTBEATs from other system ids (another autopilot on this link). Attach, measure, detach."""

    def __init__(self, link: Any, clock: Any = time.monotonic) -> None:
        self.link = link
        self._clock = clock
        self.counts: dict[str, int] = defaultdict(int)
        self.signed = 0
        self.unsigned = 0
        self.other_autopilots: dict[int, int] = {}  # sysid -> HEARTBEATs heard from an autopilot there
        self.started_s = clock()
        self.stopped_s: float | None = None
        link.taps.append(self._on)

    def _on(self, msg: Any) -> None:
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        if src != self.link.sysid:
            if msg.get_type() == "HEARTBEAT" and getattr(msg, "autopilot", 8) not in (8,):  # 8: MAV_AUTOPILOT_INVALID
                self.other_autopilots[src] = self.other_autopilots.get(src, 0) + 1
            return
        if comp != AUTOPILOT_COMPONENT:
            return
        self.counts[msg.get_type()] += 1
        if msg.get_signed():
            self.signed += 1
        else:
            self.unsigned += 1

    def restart(self) -> None:
        """Forget the counts and start the window now."""
        self.counts.clear()
        self.signed = self.unsigned = 0
        self.started_s = self._clock()

    def stop(self) -> None:
        if self._on in self.link.taps:
            self.link.taps.remove(self._on)
        self.stopped_s = self._clock()

    def rate_hz(self, name: str) -> float:
        """Messages of type `name` per second over the window (up to now, or to `stop`)."""
        end = self.stopped_s if self.stopped_s is not None else self._clock()
        span = max(end - self.started_s, 1e-9)
        return self.counts.get(name, 0) / span
