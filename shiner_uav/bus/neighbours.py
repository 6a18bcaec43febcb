"""The neighbour table: the latest validated state heard from each other drone.

Pure: payloads and times in, neighbours out; no I/O, no threads, no clocks of its own.
`now_s` is the caller's local monotonic time (receive time / query time): staleness is
judged on it alone. `now_unix_s` is the caller's unix time, used only to report each
sender's clock offset. The sender's `sent_time_s` is a plausibility check against that
sender's own earlier stamps (`shiner_uav.bus.clocks`): a companion whose clock is 5 s (or 5
years) off is still heard, a message held back for more than the window is ``late``.

With security on, payloads reach the table only after the bus verified their signature
(`shiner_uav.bus.security`); the table's checks are the same in both modes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shiner_uav.bus.clocks import ClockWindow, SenderClocks
from shiner_uav.bus.wire import (
    DEFAULT_LIMITS,
    REASONS,
    FlightState,
    StateMessage,
    WireError,
    WireLimits,
    decode_state,
    sysid_from_key,
)

COUNTER_NAMES = ("accepted", "bad_key", *REASONS, "out_of_sequence", "own_sysid", "late", "early",
                 "frame_mismatch")
"""Keys of `NeighbourTable.counters`. ``own_sysid`` counts payloads on our own key: our own
echo is never delivered by the buses, so a non-zero count means another drone uses our sysid.
``late`` / ``early``: the send time is implausible for that sender (clocks.py);
``frame_mismatch``: the sender flies in another swarm frame (another reference point).
Every offered payload increments exactly one of these. Clock findings that are not
rejections (``large_offset``: senders whose clock is more than the window's
`large_offset_s` off ours; ``clock_step``) are in `clock_counters`."""


@dataclass(frozen=True)
class Neighbour:
    """One fresh neighbour as used by a step: its last accepted message, when, and how old.

    Position and velocity (swarm-frame NED metres, m/s) and the rest read through from
    the message; `sent_time_s` is unix time at the sender.
    """

    message: StateMessage
    received_s: float  # local monotonic time the payload was accepted
    age_s: float  # query time minus received_s

    sysid = property(lambda self: self.message.sysid)
    north_m = property(lambda self: self.message.north_m)
    east_m = property(lambda self: self.message.east_m)
    down_m = property(lambda self: self.message.down_m)
    vn_mps = property(lambda self: self.message.vn_mps)
    ve_mps = property(lambda self: self.message.ve_mps)
    vd_mps = property(lambda self: self.message.vd_mps)
    sensor = property(lambda self: self.message.sensor)
    flight_state = property(lambda self: self.message.flight_state)
    seq = property(lambda self: self.message.seq)
    sent_time_s = property(lambda self: self.message.sent_time_s)


class NeighbourTable:
    """Latest accepted state per sysid; rejects bad, duplicate or out-of-order payloads.

    Sequence rule: a payload whose seq is not above the last accepted seq from that sysid is
    rejected (``out_of_sequence``) while that entry is fresh; once the entry is older than
    `staleness_s` any seq is accepted, so a rebooted agent (seq restarting at 0) is heard
    again after at most `staleness_s`.
    """

    def __init__(
        self,
        own_sysid: int,
        staleness_s: float,
        limits: WireLimits = DEFAULT_LIMITS,
        *,
        frame_id: int = 0,
        clock_window: ClockWindow | None = None,
    ) -> None:
        """`frame_id`: this drone's swarm frame (wire.frame_id_of its reference point); when
        both it and a sender's are non-zero they must agree. `clock_window`: the send-time
        plausibility window (default: late by more than `staleness_s` is late)."""
        if not staleness_s > 0:
            raise ValueError(f"`staleness_s` must be > 0, got {staleness_s}")
        self.own_sysid = own_sysid
        self.staleness_s = float(staleness_s)
        self.limits = limits
        self.frame_id = int(frame_id)
        self.clocks = SenderClocks(clock_window or ClockWindow(late_s=self.staleness_s))
        self.counters: dict[str, int] = dict.fromkeys(COUNTER_NAMES, 0)
        self._entries: dict[int, tuple[StateMessage, float]] = {}

    def offer(self, key: str, payload: bytes, now_s: float, now_unix_s: float) -> bool:
        """Validate one received payload; True if it became the sysid's latest state.

        Every rejection increments exactly one counter and changes nothing else.
        """
        try:
            key_sysid = sysid_from_key(key)
        except WireError:
            self.counters["bad_key"] += 1
            return False
        if key_sysid == self.own_sysid:
            self.counters["own_sysid"] += 1
            return False
        try:
            msg = decode_state(payload, key_sysid, now_unix_s, self.limits)
        except WireError as exc:
            self.counters[exc.reason] += 1
            return False
        if self.frame_id and msg.frame_id and msg.frame_id != self.frame_id:
            self.counters["frame_mismatch"] += 1
            return False
        previous = self._entries.get(key_sysid)
        if previous is not None:
            last, received_s = previous
            if msg.seq <= last.seq and now_s - received_s <= self.staleness_s:
                self.counters["out_of_sequence"] += 1
                return False
        verdict = self.clocks.check(key_sysid, msg.sent_time_s, now_s)
        if verdict is not None and not self._clock_stepped(previous, msg, now_s):
            self.counters[verdict] += 1
            return False
        if verdict is not None:
            self.clocks.forget(key_sysid)  # the sender's clock was stepped: follow it
        self.clocks.accept(key_sysid, msg.sent_time_s, now_s, now_unix_s)
        self._entries[key_sysid] = (msg, float(now_s))
        self.counters["accepted"] += 1
        return True

    def _clock_stepped(self, previous: tuple[StateMessage, float] | None, msg: StateMessage, now_s: float) -> bool:
        """A send time out of the window on the very next message of a sender heard moments
        ago is its clock being stepped (NTP, GPS time), not a message held back."""
        if previous is None:
            return False
        last, received_s = previous
        if msg.seq == last.seq + 1 and now_s - received_s <= self.staleness_s / 2:
            self.clocks.counters["clock_step"] += 1
            return True
        return False

    @property
    def clock_counters(self) -> dict[str, int]:
        """``large_offset`` and ``clock_step`` counts (see shiner_uav.bus.clocks)."""
        return {k: v for k, v in self.clocks.counters.items() if k in ("large_offset", "clock_step")}

    def clock_offsets(self, now_s: float, now_unix_s: float) -> dict[int, float]:
        """Each sender's clock minus ours (seconds, from its `sent_time_s`; less latency)."""
        return self.clocks.offsets(now_s, now_unix_s)  # type: ignore[return-value]

    def fresh(self, now_s: float) -> list[Neighbour]:
        """Neighbours heard within `staleness_s` of `now_s`, in sysid order."""
        out: list[Neighbour] = []
        for sysid in sorted(self._entries):
            msg, received_s = self._entries[sysid]
            age_s = now_s - received_s
            if age_s > self.staleness_s:
                continue
            out.append(Neighbour(message=msg, received_s=received_s, age_s=max(0.0, age_s)))
        return out

    def positions_ne(self, now_s: float) -> np.ndarray:
        """(K, 2) float array of fresh neighbours' (north_m, east_m), in sysid order."""
        fresh = self.fresh(now_s)
        if not fresh:
            return np.zeros((0, 2))
        return np.array([(n.north_m, n.east_m) for n in fresh], dtype=float)

    def count_fresh(self, now_s: float, states: frozenset[FlightState] | set[FlightState] | None = None) -> int:
        """How many fresh neighbours there are (optionally only those in `states`)."""
        return sum(1 for n in self.fresh(now_s) if states is None or n.flight_state in states)

    def latest(self, sysid: int) -> tuple[StateMessage, float] | None:
        """The last accepted (message, received_s) from `sysid`, fresh or not."""
        return self._entries.get(sysid)

    def __len__(self) -> int:
        return len(self._entries)
