"""One Zenoh session per process, shared by many bus endpoints (host mode, issue 12).

`ZenohSession(config, loop)` opens one session; `session.bus(swarm, sysid, ...)` (or
``open_bus("zenoh", ..., session=session)``) gives each agent of the process its own
ZenohBus: its own publishers on its own keys, its own subscriptions (cells), its own
counters and, above it, its own signer. A ZenohBus opened without a session owns a private
one (one agent per process, as on a real drone) and closes it with itself.

Receiving, without a thread per subscriber: one Zenoh subscriber is declared per distinct
key expression of the session, with a RingChannel handler (Zenoh keeps the newest
`ring_capacity` samples in Rust, dropping the oldest: a flood costs bounded memory and no
Python thread). The asyncio loop polls every ring each `poll_s` (default 50 ms) and hands
the samples, in arrival order per expression, to every endpoint listening on it: callbacks
always run on the loop thread. (zenoh-python runs each callback subscriber in a thread of
its own; measured here, polling rings costs half the CPU per message and keeps the thread
count flat: see the bus README.) Payloads are truncated to envelope.MAX_ENVELOPE_BYTES + 1
bytes (still seen as oversized); a ring found full is counted (``dropped_backlog``).

Local delivery, without echo: in a shared session each put goes out twice, once on a
publisher whose destination is REMOTE (the network: bytes on the wire unchanged) and once on
one whose destination is SESSION_LOCAL carrying the sending endpoint's token as attachment
(Zenoh's local delivery to the other agents of the process). Subscribers accept any origin
and skip the samples whose attachment is the receiving endpoint's own token. A private
session keeps today's behaviour: one publisher, subscribers of REMOTE origin only.
"""

from __future__ import annotations

import asyncio
import logging
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import zenoh

from shiner_uav.bus.base import BusError
from shiner_uav.bus.envelope import MAX_ENVELOPE_BYTES
from shiner_uav.bus.zenoh_config import load_zenoh_config, one_line

if TYPE_CHECKING:
    from shiner_uav.bus.zenoh_bus import ZenohBus

log = logging.getLogger(__name__)


def thread_count() -> int:
    """Threads of this process (Linux /proc; 0 where unknown)."""
    try:
        return len(os.listdir("/proc/self/task"))
    except OSError:
        return 0


POLL_S = 0.05
"""How often the loop empties the subscribers' rings (s): the latency it adds, at most."""

RING_CAPACITY = 1000
"""Samples a subscriber's ring keeps between two polls (the newest; older ones dropped)."""


class _Declared:
    """One Zenoh subscriber of the session and the endpoints it feeds."""

    __slots__ = ("subscriber", "targets")

    def __init__(self) -> None:
        self.subscriber: Any = None
        self.targets: tuple[ZenohBus, ...] = ()


class ZenohSession:
    """A Zenoh session for the bus endpoints of this process (see the module docstring).

    `config_path`: a JSON5 file or a profile name under configs/zenoh/ (default "peer").
    `loop`: the asyncio loop every endpoint's callbacks run on (default: the running loop).
    `local_delivery`: deliver an endpoint's puts to the other endpoints of this session
    (True for a shared session; a private one has a single endpoint). `poll_s`: how often
    the loop takes the received samples; `ring_capacity`: samples kept per subscriber
    between polls. Close it explicitly (it closes its endpoints): an interpreter exiting
    with an open session can hang.
    """

    def __init__(self, config_path: str | Path | None = None, loop: asyncio.AbstractEventLoop | None = None, *,
                 local_delivery: bool = True, poll_s: float = POLL_S, ring_capacity: int = RING_CAPACITY) -> None:
        if not poll_s > 0 or ring_capacity < 1:
            raise BusError(f"poll_s must be > 0 and ring_capacity >= 1, got {poll_s}, {ring_capacity}")
        if loop is None:
            try:
                loop = asyncio.get_running_loop()
            except RuntimeError:
                raise BusError("a Zenoh session needs an asyncio loop: pass loop= or open it inside "
                               "a running loop") from None
        self.loop = loop
        self.local_delivery = local_delivery
        self.poll_s = float(poll_s)
        self.ring_capacity = int(ring_capacity)
        self.counters: dict[str, int] = {"subscribers_declared": 0, "subscribers_undeclared": 0,
                                         "publishers_declared": 0, "polls": 0, "samples": 0}
        self._declared: dict[str, _Declared] = {}
        self._buses: list[ZenohBus] = []
        self._next_token = 1
        self._timer: asyncio.TimerHandle | None = None
        self._polling = False
        self.closed = False
        self._closing = False
        config, self.config_path = load_zenoh_config(config_path)
        try:
            self._session = zenoh.open(config)
        except zenoh.ZError as exc:
            raise BusError(f"cannot open a Zenoh session with {self.config_path}: {one_line(exc)}") from None

    def bus(self, swarm: str, sysid: int | None, **kwargs: Any) -> ZenohBus:
        """A new endpoint of this session (ZenohBus keyword arguments: cells, rx_loss, ...)."""
        from shiner_uav.bus.zenoh_bus import ZenohBus

        return ZenohBus(swarm, sysid, session=self, **kwargs)

    @property
    def buses(self) -> tuple[ZenohBus, ...]:
        """The open endpoints of this session."""
        return tuple(self._buses)

    # -- used by ZenohBus ---------------------------------------------------------------
    def _attach(self, bus: ZenohBus) -> bytes:
        if self.closed:
            raise BusError(f"the Zenoh session of {self.config_path} is closed")
        if self._buses and not self.local_delivery:
            raise BusError("this Zenoh session is private to one endpoint; open a ZenohSession to share one")
        self._buses.append(bus)
        token = self._next_token.to_bytes(4, "big")
        self._next_token += 1
        return token

    def _detach(self, bus: ZenohBus) -> None:
        for expr in [e for e, d in self._declared.items() if bus in d.targets]:
            self._remove_target(expr, bus)
        if bus in self._buses:
            self._buses.remove(bus)

    def _declare_publishers(self, key: str) -> tuple[Any, Any]:
        """(network publisher, local publisher or None) for `key`; BusError naming the key."""
        # DROP: the latest state matters, a put never blocks the loop. Not express: Zenoh's
        # TX task batches what queued meanwhile; measured on loopback here, a put costs ~20 us
        # instead of ~90 us (one socket write each), with the same latency (0.36-0.40 ms).
        options = dict(congestion_control=zenoh.CongestionControl.DROP, express=False)
        try:
            remote = self._session.declare_publisher(key, allowed_destination=zenoh.Locality.REMOTE, **options)
            local = None
            if self.local_delivery:
                local = self._session.declare_publisher(key, allowed_destination=zenoh.Locality.SESSION_LOCAL,
                                                        **options)
        except zenoh.ZError as exc:
            raise BusError(f"cannot declare a Zenoh publisher for {key}: {one_line(exc)}") from None
        self.counters["publishers_declared"] += 1
        return remote, local

    def _local_peers(self) -> bool:
        """Whether a put of one endpoint has other endpoints of this session to reach."""
        return len(self._buses) > 1

    def _add_target(self, expr: str, bus: ZenohBus) -> None:
        declared = self._declared.get(expr)
        if declared is None:
            declared = _Declared()
            origin = zenoh.Locality.ANY if self.local_delivery else zenoh.Locality.REMOTE
            try:
                declared.subscriber = self._session.declare_subscriber(
                    expr, zenoh.handlers.RingChannel(self.ring_capacity), allowed_origin=origin)
            except zenoh.ZError as exc:
                raise BusError(f"cannot declare a Zenoh subscriber on {expr}: {one_line(exc)}") from None
            self._declared[expr] = declared
            self.counters["subscribers_declared"] += 1
            if not self._polling:
                self._polling = True
                self.loop.call_soon_threadsafe(self._poll)
        if bus not in declared.targets:
            declared.targets = (*declared.targets, bus)

    def _remove_target(self, expr: str, bus: ZenohBus) -> None:
        declared = self._declared.get(expr)
        if declared is None or bus not in declared.targets:
            return
        declared.targets = tuple(b for b in declared.targets if b is not bus)
        if declared.targets:
            return
        del self._declared[expr]
        self.counters["subscribers_undeclared"] += 1
        try:
            declared.subscriber.undeclare()
        except zenoh.ZError as exc:
            log.warning("undeclaring the Zenoh subscriber on %s failed: %s", expr, one_line(exc))

    # -- receiving: the loop polls the rings ---------------------------------------------
    def poll_now(self) -> None:
        """Loop thread: take the waiting samples now (an agent does so at each tick and right
        before each step, so the step sees the newest states and the loop wakes up once for
        both); the next timed poll comes poll_s after this one. Private sessions only: a
        session shared by many agents keeps its timed poll (one poll of every ring per
        agent tick would grow with the square of the agents)."""
        if self._polling and not self.closed and not self.local_delivery:
            self._poll()

    def _poll(self) -> None:
        """Loop thread: take every sample waiting in every ring, hand it to its endpoints,
        and come back in poll_s (while anything is declared)."""
        if self._timer is not None:
            self._timer.cancel()
        self._timer = None
        if self.closed or not self._declared:
            self._polling = False
            return
        self.counters["polls"] += 1
        for expr, declared in list(self._declared.items()):
            receive = declared.subscriber.try_recv
            taken = 0
            while taken < self.ring_capacity:
                sample = receive()
                if sample is None:
                    break
                taken += 1
                if declared.targets:
                    self._dispatch(expr, declared.targets, sample)
            if taken >= self.ring_capacity:  # full: Zenoh may have dropped the oldest
                for bus in declared.targets:
                    bus.counters["dropped_backlog"] += 1
            self.counters["samples"] += taken
        self._timer = self.loop.call_later(self.poll_s, self._poll)

    def _dispatch(self, expr: str, targets: tuple[ZenohBus, ...], sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.PUT:
            return
        data = sample.payload.to_bytes()
        truncated = len(data) > MAX_ENVELOPE_BYTES
        if truncated:
            data = data[: MAX_ENVELOPE_BYTES + 1]
        attachment = sample.attachment
        origin = attachment.to_bytes() if attachment is not None else None
        key = str(sample.key_expr)
        for bus in targets:
            if origin is not None and origin == bus.token:
                continue  # this endpoint's own put, delivered locally: never an echo
            if bus._admit(truncated):
                bus._deliver(expr, key, data)

    # -- lifecycle and diagnostics --------------------------------------------------------
    def close(self) -> None:
        """Close every endpoint of this session, then the session; idempotent."""
        if self.closed or self._closing:
            return
        self._closing = True
        for bus in list(self._buses):
            bus.close()
        self.closed = True
        if self._timer is not None:
            self._timer.cancel()
        try:
            self._session.close()
        except zenoh.ZError as exc:
            log.warning("closing the Zenoh session failed: %s", one_line(exc))

    def connected_zids(self) -> list[str]:
        """Zenoh ids of the peers and routers this session is connected to."""
        if self.closed:
            return []
        info = self._session.info
        return [str(z) for z in info.peers_zid()] + [str(z) for z in info.routers_zid()]

    def zid(self) -> str:
        """This session's Zenoh id."""
        return str(self._session.info.zid())
