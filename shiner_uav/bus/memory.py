"""An in-memory bus for tests: many MemoryBus endpoints on one MemoryNetwork.

Delivery is synchronous inside `publish` / `put` by default (deterministic, fake-clock
friendly); with a `loop` it is scheduled on that loop like the Zenoh bus. Subscriptions
match key expressions as Zenoh does (`keyexpr.key_matches`), and as with Zenoh a payload
reaches only the endpoints subscribed to its key (so `received` counts what an endpoint
would receive over the network). Failure injection: seeded
random drops, per-link blocking, a fixed delay (needs a `clock`, then `pump()` delivers
what is due, or a `loop`, then loop.call_later), and `inject` for raw/hostile payloads.
"""

from __future__ import annotations

import heapq
import itertools
import random
from typing import Any

from shiner_uav.bus.base import BusError, Callback, RxLoss
from shiner_uav.bus.cells import CellGrid
from shiner_uav.bus.keyexpr import key_matches, validate_swarm
from shiner_uav.bus.routing import StateRouting


class MemoryNetwork:
    """The shared medium. `delay_s` > 0 needs a `clock` (Clock with now()) or a `loop`."""

    def __init__(
        self,
        loop: Any = None,
        *,
        clock: Any = None,
        delay_s: float = 0.0,
        drop_probability: float = 0.0,
        seed: int = 0,
    ) -> None:
        if not 0.0 <= drop_probability <= 1.0:
            raise ValueError(f"`drop_probability` must be in [0, 1], got {drop_probability}")
        if delay_s < 0:
            raise ValueError(f"`delay_s` must be >= 0, got {delay_s}")
        if delay_s > 0 and clock is None and loop is None:
            raise ValueError("`delay_s` > 0 needs a clock (then call pump()) or a loop")
        self.loop = loop
        self.clock = clock
        self.delay_s = float(delay_s)
        self.drop_probability = float(drop_probability)
        self._rng = random.Random(seed)
        self._buses: list[MemoryBus] = []
        self._blocked: set[tuple[int | None, int | None]] = set()
        self._queue: list[tuple[float, int, MemoryBus, str, bytes]] = []
        self._order = itertools.count()
        self.counters: dict[str, int] = {"published": 0, "delivered": 0, "dropped": 0, "blocked": 0}
        self.taps: list[Callback] = []
        """Called with every (key, payload) sent on the network: a passive eavesdropper."""

    # -- failure injection ------------------------------------------------------------
    def block(self, src_sysid: int, dst_sysid: int | None = None) -> None:
        """Drop everything `src_sysid` publishes (to `dst_sysid` only, if given)."""
        self._blocked.add((src_sysid, dst_sysid))

    def unblock(self, src_sysid: int, dst_sysid: int | None = None) -> None:
        """Undo one `block` call."""
        self._blocked.discard((src_sysid, dst_sysid))

    def inject(self, swarm: str, key: str, payload: bytes) -> None:
        """Deliver raw bytes on `key` to every bus of `swarm` (a hostile or broken peer).

        Injection reaches every callback even if the key matches none of its expressions,
        so that receivers' own key validation is exercised too."""
        for bus in list(self._buses):
            if bus.swarm == swarm:
                self._deliver(bus, key, bytes(payload), True)

    def pump(self) -> int:
        """Deliver queued (delayed) payloads that are due at clock.now(); returns how many."""
        if self.clock is None:
            return 0
        now_s = self.clock.now()
        count = 0
        while self._queue and self._queue[0][0] <= now_s + 1e-12:
            _, _, bus, key, payload = heapq.heappop(self._queue)
            self._deliver(bus, key, payload)
            count += 1
        return count

    def pending(self) -> int:
        """Payloads queued for later delivery."""
        return len(self._queue)

    # -- used by MemoryBus ------------------------------------------------------------
    def _attach(self, bus: MemoryBus) -> None:
        self._buses.append(bus)

    def _detach(self, bus: MemoryBus) -> None:
        if bus in self._buses:
            self._buses.remove(bus)

    def _send(self, sender: MemoryBus, key: str, payload: bytes) -> None:
        self.counters["published"] += 1
        for tap in list(self.taps):
            tap(key, payload)
        if self.delay_s > 0 and self.clock is not None:
            self.pump()
        for bus in list(self._buses):
            if bus is sender or bus.swarm != sender.swarm or not bus._wants(key):
                continue  # like Zenoh: a payload only travels to endpoints subscribed to its key
            if (sender.sysid, None) in self._blocked or (sender.sysid, bus.sysid) in self._blocked:
                self.counters["blocked"] += 1
                continue
            if self.drop_probability and self._rng.random() < self.drop_probability:
                self.counters["dropped"] += 1
                continue
            if self.delay_s > 0 and self.clock is not None:
                due_s = self.clock.now() + self.delay_s
                heapq.heappush(self._queue, (due_s, next(self._order), bus, key, payload))
            elif self.delay_s > 0:
                self.loop.call_later(self.delay_s, self._deliver, bus, key, payload)
            elif self.loop is not None:
                self.loop.call_soon_threadsafe(self._deliver, bus, key, payload)
            else:
                self._deliver(bus, key, payload)

    def _deliver(self, bus: MemoryBus, key: str, payload: bytes, raw: bool = False) -> None:
        if bus.closed:
            return
        self.counters["delivered"] += 1
        bus._receive(key, payload, raw)


class MemoryBus(StateRouting):
    """One endpoint on a MemoryNetwork; implements the Bus protocol (publish, subscribe and
    set_position from `shiner_uav.bus.routing`).

    `sysid` None is a ground station (it cannot `publish` a state). `cells`: the cell
    scheme's grid (None: all-to-all). `rx_loss`: probability of dropping each received
    payload (seeded by `seed`).
    """

    def __init__(self, network: MemoryNetwork, swarm: str, sysid: int | None, *, rx_loss: float = 0.0,
                 seed: int = 0, cells: CellGrid | None = None) -> None:
        self.network = network
        self.swarm = validate_swarm(swarm)
        self.sysid = sysid
        self.closed = False
        self.counters: dict[str, int] = {"published": 0, "received": 0, "received_bytes": 0, "rx_dropped": 0}
        self._subs: dict[str, list[Callback]] = {}
        self._rx_loss = RxLoss(rx_loss, seed)
        self._init_routing(cells, self.counters)
        network._attach(self)

    def put(self, key: str, payload: bytes) -> None:
        """Send `payload` on `key` to the other buses of this swarm."""
        if self.closed:
            raise BusError(f"memory bus of {self.swarm}/{self.sysid} is closed")
        self.counters["published"] += 1
        self.network._send(self, key, bytes(payload))

    def listen(self, key_expr: str, callback: Callback) -> None:
        """Call `callback(key, payload)` for every payload on a key matching `key_expr`."""
        self._subs.setdefault(key_expr, []).append(callback)

    def unlisten(self, key_expr: str, callback: Callback) -> None:
        """Undo one `listen(key_expr, callback)` (nothing if there is none)."""
        callbacks = self._subs.get(key_expr)
        if callbacks and callback in callbacks:
            callbacks.remove(callback)
            if not callbacks:
                del self._subs[key_expr]

    def close(self) -> None:
        """Leave the network; idempotent."""
        self.closed = True
        self.network._detach(self)

    def _wants(self, key: str) -> bool:
        return any(key_matches(expr, key) for expr in self._subs)

    def _receive(self, key: str, payload: bytes, raw: bool = False) -> None:
        self.counters["received"] += 1
        self.counters["received_bytes"] += len(payload)
        if self._rx_loss.drop():
            self.counters["rx_dropped"] += 1
            return
        for expr, callbacks in list(self._subs.items()):
            if raw or key_matches(expr, key):
                for callback in list(callbacks):
                    callback(key, payload)
