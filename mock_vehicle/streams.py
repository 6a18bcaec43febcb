"""Telemetry stream scheduler: message intervals per link (per MAVLink channel).

ArduPilot keeps stream rates per channel (GCS_MAVLINK::set_ap_message_interval and the
SRn_ rates of REQUEST_DATA_STREAM, one GCS_MAVLINK object per serial port) and so does
PX4 (one Mavlink instance per link, MAVLINK_MSG_ID_SET_MESSAGE_INTERVAL handled by the
instance that received it). A ground station on one link therefore cannot change what
another link gets. Pure bookkeeping on the caller's clock; no messages are built here.
"""

from __future__ import annotations

import math
from typing import Iterable

MIN_INTERVAL_S = 0.002  # 500 Hz: faster requests are clamped (ArduPilot caps at its loop rate)


class _LinkStreams:
    __slots__ = ("intervals", "due", "next_any")

    def __init__(self, defaults: dict[int, float], now_s: float) -> None:
        self.intervals: dict[int, float] = dict(defaults)
        self.due: dict[int, float] = {msg_id: now_s for msg_id in defaults}
        self.next_any = now_s if defaults else math.inf


class StreamScheduler:
    """Which message ids are due on which link; intervals in seconds."""

    def __init__(self, defaults: dict[int, float], links: Iterable[int] = (0,), now_s: float = 0.0) -> None:
        self.defaults = dict(defaults)
        self._initial_links = tuple(links)
        self.links: dict[int, _LinkStreams] = {}
        self.reset(now_s)

    def reset(self, now_s: float) -> None:
        """Every known link back to the defaults (as after a boot)."""
        for link_id in set(self._initial_links) | set(self.links):
            self.links[link_id] = _LinkStreams(self.defaults, now_s)

    def _link(self, link_id: int, now_s: float) -> _LinkStreams:
        link = self.links.get(link_id)
        if link is None:
            link = self.links[link_id] = _LinkStreams(self.defaults, now_s)
        return link

    def interval_s(self, link_id: int, msg_id: int) -> float | None:
        """Interval of msg_id on the link, s (None: not streamed)."""
        link = self.links.get(link_id)
        intervals = link.intervals if link is not None else self.defaults
        return intervals.get(msg_id)

    def set_interval(self, link_id: int, msg_id: int, interval_s: float | None, now_s: float) -> None:
        """Stream msg_id every interval_s on the link (None stops it); the first one goes out at once."""
        link = self._link(link_id, now_s)
        if interval_s is None:
            link.intervals.pop(msg_id, None)
            link.due.pop(msg_id, None)
            return
        link.intervals[msg_id] = max(MIN_INTERVAL_S, interval_s)
        link.due[msg_id] = now_s
        link.next_any = min(link.next_any, now_s)

    def reset_message(self, link_id: int, msg_id: int, now_s: float) -> None:
        """Back to the default rate for msg_id (interval 0 of SET_MESSAGE_INTERVAL)."""
        self.set_interval(link_id, msg_id, self.defaults.get(msg_id), now_s)

    def due(self, now_s: float) -> list[tuple[int, int]]:
        """(link_id, msg_id) pairs due now; each is rescheduled one interval on."""
        out: list[tuple[int, int]] = []
        t = now_s + 1e-9
        for link_id, link in self.links.items():
            if t < link.next_any:
                continue
            next_any = math.inf
            due = link.due
            for msg_id, interval in link.intervals.items():
                when = due.get(msg_id, now_s)
                if t >= when:
                    out.append((link_id, msg_id))
                    when += interval
                    if when <= now_s:  # fell behind (a starved loop): do not send a burst
                        when = now_s + interval
                    due[msg_id] = when
                if when < next_any:
                    next_any = when
            link.next_any = next_any
        return out
