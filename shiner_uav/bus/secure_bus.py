"""A Bus that signs on publish and verifies on receive: the security layer of the bus.

Wraps any raw bus (Zenoh, memory). `publish` / `put` wrap the message in a signed envelope
(security.Signer); every received payload goes through the Verifier before any callback
sees it, so the neighbour table, the command handler and the ground station only ever get
genuine message bodies (the bytes of `shiner_uav.bus.wire` / `messages`). The agent keeps
its code: `bus.publish(encode_state(msg))`, `bus.subscribe(cb)`, `table.offer(key, body, ...)`.
Keys (all-to-all or cells, `shiner_uav.bus.routing`) are chosen here, above the signatures:
a state is signed for the cell key it is sent on. The inner bus is opened without a grid.
"""

from __future__ import annotations

import time
from typing import Callable

from shiner_uav.bus.base import Bus, Callback
from shiner_uav.bus.cells import CellGrid
from shiner_uav.bus.keyexpr import validate_swarm
from shiner_uav.bus.routing import StateRouting
from shiner_uav.bus.security import BusSecurity, Rejected, Verifier


class SecureBus(StateRouting):
    """Signed messages over `inner` (see the module docstring).

    `now_s` / `unix_s`: the receiver's monotonic and unix clocks, read at each receive
    (injected for fake-clock tests). `cells`: the cell scheme's grid (None: all-to-all).
    `counters`: the inner bus's counters plus ``verified``, ``rejected`` (all refusals), one
    ``rejected_<reason>`` per reason, and the routing counters (cells declared/undeclared).
    """

    def __init__(
        self,
        inner: Bus,
        swarm: str,
        sysid: int | None,
        security: BusSecurity,
        *,
        now_s: Callable[[], float] = time.monotonic,
        unix_s: Callable[[], float] = time.time,
        cells: CellGrid | None = None,
    ) -> None:
        if not security.secure:
            raise ValueError("SecureBus needs a secure BusSecurity (a signer and a roster)")
        self.inner = inner
        self.swarm = validate_swarm(swarm)
        self.sysid = sysid
        self.signer = security.signer
        self.verifier: Verifier = security.verifier(swarm)
        self._now_s = now_s
        self._unix_s = unix_s
        self._listeners: dict[str, tuple[list[Callback], Callback]] = {}
        self._routing_counts: dict[str, int] = {}
        self._init_routing(cells, self._routing_counts)

    @property
    def counters(self) -> dict[str, int]:
        out = dict(self.inner.counters)
        sec = self.verifier.counters
        out["verified"] = sec["verified"]
        out["rejected"] = self.verifier.rejected_total()
        out["decimated"] = sec["decimated"]
        out.update({f"rejected_{k}": v for k, v in sec.items() if k not in ("verified", "decimated")})
        out.update(self._routing_counts)
        return out

    def put(self, key: str, payload: bytes) -> None:
        """Sign `payload` for `key` and send it."""
        assert self.signer is not None
        self.inner.put(key, self.signer.sign(key, bytes(payload)))

    def listen(self, key_expr: str, callback: Callback) -> None:
        """`callback(key, body)` for every verified message on a key matching `key_expr`."""
        entry = self._listeners.get(key_expr)
        if entry is not None:
            entry[0].append(callback)
            return
        callbacks = [callback]

        def receive(key: str, payload: bytes) -> None:
            self._receive(callbacks, key, payload)

        self.inner.listen(key_expr, receive)
        self._listeners[key_expr] = (callbacks, receive)

    def unlisten(self, key_expr: str, callback: Callback) -> None:
        """Undo one `listen(key_expr, callback)` (nothing if there is none)."""
        entry = self._listeners.get(key_expr)
        if entry is None or callback not in entry[0]:
            return
        entry[0].remove(callback)
        if not entry[0]:
            del self._listeners[key_expr]
            self.inner.unlisten(key_expr, entry[1])

    def _receive(self, callbacks: list[Callback], key: str, payload: bytes) -> None:
        try:
            body = self.verifier.verify(key, payload, self._now_s(), self._unix_s())
        except Rejected:
            return
        for callback in list(callbacks):
            callback(key, body)

    def poll(self) -> None:
        """Deliver what the inner bus has received now (if it polls; see ZenohBus.poll)."""
        poll = getattr(self.inner, "poll", None)
        if poll is not None:
            poll()

    def set_roster(self, roster) -> None:
        """Verify against a new roster from now on (after `keys add` / `keys revoke`)."""
        self.verifier.set_roster(roster)

    def close(self) -> None:
        self.inner.close()
