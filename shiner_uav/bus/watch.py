"""A listen-only observer of a swarm's states, for the fuzz and attack scripts.

It never publishes. With a roster it verifies every state's signature (so what it counts is
genuine, whatever else is on the bus); without one it reads the message inside an envelope
unverified (signatures do not hide content: what an attacker sees) or a bare unsigned one. It records each sysid's states with local receive times, and the raw payloads it
heard (for replays).
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field

from shiner_uav.bus.errors import WireError
from shiner_uav.bus.hostile import body_of
from shiner_uav.bus.keyexpr import parse_key, swarm_wildcard
from shiner_uav.bus.security import Rejected, Verifier
from shiner_uav.bus.wire import StateMessage, decode_state
from shiner_uav.keys.roster import Roster


@dataclass
class Track:
    """What was heard from one sysid: (receive monotonic s, message)."""

    states: list[tuple[float, StateMessage]] = field(default_factory=list)

    def since(self, t_s: float) -> list[tuple[float, StateMessage]]:
        return [(t, m) for t, m in self.states if t >= t_s]


class StateWatch:
    """Listens on ``shiner/<swarm>/**`` through `bus` (a raw bus endpoint, sysid None)."""

    def __init__(self, bus, swarm: str, roster: Roster | None = None, keep_raw: int = 2000) -> None:
        self.swarm = swarm
        self.verifier = Verifier(swarm, roster, verify_rate_hz=1000.0, verify_burst=1000.0) if roster else None
        self.tracks: dict[int, Track] = {}
        self.raw: deque[tuple[float, str, bytes]] = deque(maxlen=keep_raw)
        self.refused = 0
        bus.listen(swarm_wildcard(swarm), self._on)

    def _on(self, key: str, payload: bytes) -> None:
        now = time.monotonic()
        try:
            parsed = parse_key(key, self.swarm)
        except WireError:
            self.refused += 1
            return
        body = body_of(payload)
        if self.verifier is not None:
            try:
                body = self.verifier.verify(key, payload, now, time.time())
            except Rejected:
                self.refused += 1
                return
        self.raw.append((now, key, payload))
        if parsed.channel != "state":
            return
        try:
            msg = decode_state(body, parsed.sysid)  # type: ignore[arg-type]
        except WireError:
            self.refused += 1
            return
        self.tracks.setdefault(msg.sysid, Track()).states.append((now, msg))

    def heard(self, since_s: float = 0.0) -> list[int]:
        """Sysids with at least one state received since `since_s` (monotonic)."""
        return sorted(s for s, t in self.tracks.items() if t.since(since_s))

    def latest(self, sysid: int) -> StateMessage | None:
        track = self.tracks.get(sysid)
        return track.states[-1][1] if track and track.states else None

    def alive_and_moving(self, sysid: int, since_s: float) -> tuple[bool, str]:
        """Whether `sysid`'s states kept arriving since `since_s` with an increasing seq and a
        position that changed; and a one-line reason."""
        states = self.tracks.get(sysid, Track()).since(since_s)
        if len(states) < 3:
            return False, f"sysid {sysid}: {len(states)} state(s) since the start"
        seqs = [m.seq for _, m in states]
        if seqs != sorted(seqs) or seqs[-1] <= seqs[0]:
            return False, f"sysid {sysid}: seq did not advance ({seqs[0]}..{seqs[-1]})"
        positions = {(round(m.north_m, 3), round(m.east_m, 3), round(m.down_m, 3)) for _, m in states}
        if len(positions) < 2:
            return False, f"sysid {sysid}: position never changed"
        last = states[-1][1]
        return True, (f"sysid {sysid}: {len(states)} states, seq {seqs[0]}..{seqs[-1]}, last "
                      f"{last.flight_state.name} at ({last.north_m:.1f}, {last.east_m:.1f}) m")
