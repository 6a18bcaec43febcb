"""When did the swarm become ready? The moment the wait_swarm-th vehicle first published READY.

Every agent hears those READY messages within network latency of each other, so they all
derive (nearly) the same instant and take their first step at the same grid point, where each
agent's own view of "enough vehicles are ready" would differ by up to a publish period.
"""

from __future__ import annotations

from collections.abc import Iterable


class ReadyTimes:
    """First-READY times (monotonic receipt, or own publication) per sysid."""

    def __init__(self, own_sysid: int) -> None:
        self.own_sysid = own_sysid
        self._first_s: dict[int, float] = {}

    def note(self, sysid: int, ready: bool, now_s: float) -> None:
        """A message from `sysid` (or our own publication) with its ready state."""
        if ready:
            self._first_s.setdefault(sysid, now_s)
        else:
            self._first_s.pop(sysid, None)

    def since_s(self, ready_neighbours: Iterable[int], needed: int) -> float | None:
        """When the needed-th of the ready vehicles (self included) first published READY; None if
        fewer are ready, or our own READY is not out yet (the others cannot know of it)."""
        own = self._first_s.get(self.own_sysid)
        if own is None:
            return None
        ready = set(ready_neighbours)
        times = sorted([t for sysid, t in self._first_s.items() if sysid in ready and sysid != self.own_sysid] + [own])
        return times[needed - 1] if len(times) >= needed else None
