"""The typed bus API of a drone (status out, commands in, acks out) and of a ground station.

Both sit on a Bus from `open_bus` (secure or not; with security on, everything they hear was
verified first). Decided, as an operator would want:

- A drone hears commands on ``cmd/*``, ignores those not addressed to it, hands each
  `cmd_id` to the agent once, and answers a retransmission of an already acknowledged
  command with the same ack again (the ground station resends until everyone answered).
- Commands are ordered by the operator's send time: one older than the newest command
  already handed over is ``superseded`` (a `land` delayed in the network never undoes a
  later `go`, and the reverse). A drone never needs the ground's clock to be right.
- A ground station keeps the latest status of each sysid, the neighbour-table view of the
  states (receive-time staleness), and every ack per command.
"""

from __future__ import annotations

import asyncio
import secrets
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Awaitable, Callable, Iterable

from shiner_uav.bus.base import Bus
from shiner_uav.bus.errors import WireError
from shiner_uav.bus.keyexpr import ACK, CMD, STATUS, ack_key, channel_wildcard, cmd_key, parse_key, status_key
from shiner_uav.bus.messages import (
    MAX_CMD_ID,
    CommandAck,
    StatusMessage,
    SwarmCommand,
    decode_ack,
    decode_command,
    decode_status,
    encode_message,
    make_ack,
    make_command,
)
from shiner_uav.bus.neighbours import NeighbourTable

CommandCallback = Callable[[SwarmCommand], None]


class DroneEndpoint:
    """A drone's status, commands and acks on `bus` (which also carries its states).

    `unix_s`: the clock for the acks' sent time. `counters`: status_published,
    acks_published, commands (handed to the agent), duplicates, not_for_us, superseded,
    and one ``cmd_<reason>`` per refused command payload (malformed, implausible, ...).
    """

    def __init__(self, bus: Bus, swarm: str, sysid: int, *, unix_s: Callable[[], float] = time.time,
                 remember: int = 64) -> None:
        self.bus = bus
        self.swarm = swarm
        self.sysid = sysid
        self._unix_s = unix_s
        self._status_key = status_key(swarm, sysid)
        self._ack_key = ack_key(swarm, sysid)
        self._callbacks: list[CommandCallback] = []
        self._seen: OrderedDict[int, CommandAck | None] = OrderedDict()
        self._remember = remember
        self._newest_sent_s = float("-inf")
        self.last_cmd_id = 0
        self.counters: dict[str, int] = {"status_published": 0, "acks_published": 0, "commands": 0,
                                         "duplicates": 0, "not_for_us": 0, "superseded": 0}
        bus.listen(channel_wildcard(swarm, CMD), self._on_command)

    @property
    def authenticated(self) -> bool:
        """Whether commands reaching `on_command` were verified against the operator key
        (False on an insecure bus: then anyone on the network can send them)."""
        from shiner_uav.bus.secure_bus import SecureBus

        return isinstance(self.bus, SecureBus)

    def publish_status(self, status: StatusMessage) -> None:
        """Put this drone's 1 Hz status."""
        if status.sysid != self.sysid:
            raise ValueError(f"status of sysid {status.sysid} on the endpoint of sysid {self.sysid}")
        self.bus.put(self._status_key, encode_message(status))
        self.counters["status_published"] += 1

    def on_command(self, callback: CommandCallback) -> None:
        """`callback(cmd)` once per new command addressed to this drone."""
        self._callbacks.append(callback)

    def acknowledge(self, cmd: SwarmCommand, accepted: bool, detail: str, phase: str) -> CommandAck:
        """Publish (and remember, for retransmissions) this drone's answer to `cmd`."""
        ack = make_ack(self.sysid, cmd, accepted, detail, phase, self._unix_s())
        self._seen[cmd.cmd_id] = ack
        self._publish_ack(ack)
        return ack

    def _publish_ack(self, ack: CommandAck) -> None:
        self.bus.put(self._ack_key, encode_message(ack))
        self.counters["acks_published"] += 1

    def _count(self, name: str) -> None:
        self.counters[name] = self.counters.get(name, 0) + 1

    def _on_command(self, key: str, payload: bytes) -> None:
        try:
            kind = parse_key(key, self.swarm).kind
            cmd = decode_command(payload, kind)
        except WireError as exc:
            self._count(f"cmd_{exc.reason}")
            return
        if not cmd.targets_sysid(self.sysid):
            self._count("not_for_us")
            return
        if cmd.cmd_id in self._seen:
            self._count("duplicates")
            ack = self._seen[cmd.cmd_id]
            if ack is not None:
                self._publish_ack(ack)
            return
        if cmd.sent_time_s < self._newest_sent_s:
            self._count("superseded")
            return
        self._newest_sent_s = cmd.sent_time_s
        self._seen[cmd.cmd_id] = None
        while len(self._seen) > self._remember:
            self._seen.popitem(last=False)
        self.last_cmd_id = cmd.cmd_id
        self._count("commands")
        for callback in list(self._callbacks):
            callback(cmd)


@dataclass
class CommandResult:
    """Who answered one command within the timeout."""

    command: SwarmCommand
    acks: dict[int, CommandAck] = field(default_factory=dict)
    missing: list[int] = field(default_factory=list)
    sends: int = 0

    @property
    def accepted(self) -> list[int]:
        return sorted(s for s, a in self.acks.items() if a.accepted)

    @property
    def refused(self) -> list[int]:
        return sorted(s for s, a in self.acks.items() if not a.accepted)


class GroundStation:
    """An operator session: sends commands (signed with the operator key when the bus is
    secure), hears acks, statuses and states. `now_s` / `unix_s`: its clocks."""

    def __init__(self, bus: Bus, swarm: str, *, now_s: Callable[[], float] = time.monotonic,
                 unix_s: Callable[[], float] = time.time, staleness_s: float = 2.0) -> None:
        self.bus = bus
        self.swarm = swarm
        self._now_s = now_s
        self._unix_s = unix_s
        self.states = NeighbourTable(own_sysid=0, staleness_s=staleness_s)
        self.statuses: dict[int, tuple[StatusMessage, float]] = {}
        self.acks: dict[int, dict[int, CommandAck]] = {}
        self.counters: dict[str, int] = {"commands_sent": 0, "acks": 0, "statuses": 0, "acks_unknown_cmd": 0}
        self._sent: dict[int, SwarmCommand] = {}
        self._ack_callbacks: list[Callable[[CommandAck], None]] = []
        self._status_callbacks: list[Callable[[StatusMessage], None]] = []
        bus.subscribe(lambda key, payload: self.states.offer(key, payload, self._now_s(), self._unix_s()))
        bus.listen(channel_wildcard(swarm, STATUS), self._on_status)
        bus.listen(channel_wildcard(swarm, ACK), self._on_ack)

    def _count(self, name: str) -> None:
        self.counters[name] = self.counters.get(name, 0) + 1

    # -- sending ------------------------------------------------------------------------
    def send(self, kind: str, targets: Iterable[int] | None = None,
             reference: tuple[float, float, float] | None = None) -> SwarmCommand:
        """Publish a new command (ValueError naming the field if it is not valid)."""
        cmd = make_command(secrets.randbelow(MAX_CMD_ID) + 1, kind, self._unix_s(), targets, reference)
        self._sent[cmd.cmd_id] = cmd
        self.acks.setdefault(cmd.cmd_id, {})
        self.resend(cmd)
        return cmd

    def resend(self, cmd: SwarmCommand) -> None:
        """Publish `cmd` again (same cmd_id; drones that acked answer with the same ack)."""
        self.bus.put(cmd_key(self.swarm, cmd.kind), encode_message(cmd))
        self._count("commands_sent")

    async def command(
        self,
        kind: str,
        expected: Iterable[int],
        *,
        targets: Iterable[int] | None = None,
        reference: tuple[float, float, float] | None = None,
        timeout_s: float = 5.0,
        resend_s: float = 0.5,
        sleep: Callable[[float], Awaitable[None]] = asyncio.sleep,
    ) -> CommandResult:
        """Send a command and resend it every `resend_s` until every sysid in `expected`
        answered or `timeout_s` passed (on this station's monotonic clock)."""
        want = sorted(set(expected))
        cmd = self.send(kind, targets, reference)
        result = CommandResult(cmd, sends=1)
        start = self._now_s()
        next_send = start + resend_s
        while True:
            answered = self.acks.get(cmd.cmd_id, {})
            if all(s in answered for s in want):
                break
            now = self._now_s()
            if now - start >= timeout_s:
                break
            if now >= next_send:
                self.resend(cmd)
                result.sends += 1
                next_send = now + resend_s
            await sleep(min(0.05, resend_s))
        result.acks = dict(self.acks.get(cmd.cmd_id, {}))
        result.missing = [s for s in want if s not in result.acks]
        return result

    # -- hearing ------------------------------------------------------------------------
    def on_ack(self, callback: Callable[[CommandAck], None]) -> None:
        self._ack_callbacks.append(callback)

    def on_status(self, callback: Callable[[StatusMessage], None]) -> None:
        self._status_callbacks.append(callback)

    def clock_offsets(self) -> dict[int, float]:
        """Each drone's clock minus this station's (seconds, from its latest status's send
        time against the receive time; includes the network latency)."""
        now_mono, now_unix = self._now_s(), self._unix_s()
        return {s: st.sent_time_s - (now_unix - (now_mono - rx)) for s, (st, rx) in self.statuses.items()}

    def _on_ack(self, key: str, payload: bytes) -> None:
        try:
            ack = decode_ack(payload, parse_key(key, self.swarm).sysid)
        except WireError as exc:
            self._count(f"ack_{exc.reason}")
            return
        sent = self._sent.get(ack.cmd_id)
        if sent is None or sent.kind != ack.kind:
            self._count("acks_unknown_cmd")
            return
        self.acks[ack.cmd_id][ack.sysid] = ack
        self._count("acks")
        for callback in list(self._ack_callbacks):
            callback(ack)

    def _on_status(self, key: str, payload: bytes) -> None:
        try:
            status = decode_status(payload, parse_key(key, self.swarm).sysid)
        except WireError as exc:
            self._count(f"status_{exc.reason}")
            return
        previous = self.statuses.get(status.sysid)
        if previous is not None and status.seq <= previous[0].seq and self._now_s() - previous[1] < 10.0:
            self._count("status_out_of_sequence")
            return
        self.statuses[status.sysid] = (status, self._now_s())
        self._count("statuses")
        for callback in list(self._status_callbacks):
            callback(status)
