"""A Bus that signs on publish and verifies on receive: the security layer of the bus.

Wraps any raw bus (Zenoh, memory). `publish` / `put` wrap the message in a signed envelope
(security.Signer); every received payload goes through the Verifier before any callback
sees it, so the neighbour table, the command handler and the ground station only ever get
genuine message bodies (the bytes of `shiner_uav.bus.wire` / `messages`). The agent keeps
its code: `bus.publish(encode_state(msg))`, `bus.subscribe(cb)`, `table.offer(key, body, ...)`.
Keys (all-to-all or cells, `shiner_uav.bus.routing`) are chosen here, above the signatures:
a state is signed for the cell key it is sent on. The inner bus is opened without a grid.

Lazy states (`lazy_states=True`, the agent's choice): a state is checked at once for
everything but its signature (`Verifier.precheck`: bad key, unsigned, unknown or revoked
sender, replay, clock window, each counted as ever) and kept, unverified, as a candidate of
its key; nothing reaches the callbacks until `verify_pending()`, which takes each key's
newest candidate (highest stamp), verifies its signature and delivers it, falling back to
the next newest when one fails (counted ``bad_signature``); the older candidates of that
key are dropped unverified (``superseded``, not a refusal). A state that is never used
costs no signature check, and a forged one is never delivered. Candidates are kept per key
up to the verification burst (the lowest stamps go first: ``superseded``), so a flood
costs bounded memory and no more signature checks than the rate limit allows. Commands,
statuses and acks are always verified at receipt. During a delivery, `delivery_delay_s` says
how long ago the payload was received (0 when delivered at once), so the receiver judges
staleness and latency on the receipt time.
"""

from __future__ import annotations

import logging
import time
from typing import Callable

from shiner_uav.bus.base import Bus, Callback
from shiner_uav.bus.cells import CellGrid
from shiner_uav.bus.keyexpr import validate_swarm
from shiner_uav.bus.routing import StateRouting
from shiner_uav.bus.keyexpr import STATE
from shiner_uav.bus.security import NOT_REJECTIONS, BusSecurity, Candidate, Rejected, Verifier

log = logging.getLogger(__name__)


class SecureBus(StateRouting):
    """Signed messages over `inner` (see the module docstring).

    `now_s` / `unix_s`: the receiver's monotonic and unix clocks, read at each receive
    (injected for fake-clock tests). `cells`: the cell scheme's grid (None: all-to-all).
    `counters`: the inner bus's counters plus ``verified``, ``rejected`` (all refusals), one
    ``rejected_<reason>`` per reason, ``decimated`` and ``superseded`` (skipped unverified,
    not refusals), and the routing counters (cells declared/undeclared). `lazy_states`: see
    the module docstring.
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
        lazy_states: bool = False,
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
        self.lazy_states = bool(lazy_states)
        self.max_candidates = max(1, int(self.verifier.verify_burst))
        self._pending: dict[str, list[tuple[Candidate, list[Callback]]]] = {}  # logical key -> by stamp
        self.delivery_delay_s = 0.0
        self._callback_errors = 0
        self._routing_counts: dict[str, int] = {}
        self._init_routing(cells, self._routing_counts)

    @property
    def counters(self) -> dict[str, int]:
        out = dict(self.inner.counters)
        sec = self.verifier.counters
        out["verified"] = sec["verified"]
        out["rejected"] = self.verifier.rejected_total()
        out["decimated"] = sec["decimated"]
        out["superseded"] = sec["superseded"]
        out["callback_errors"] = out.get("callback_errors", 0) + self._callback_errors
        out.update({f"rejected_{k}": v for k, v in sec.items() if k not in NOT_REJECTIONS})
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
        verifier = self.verifier
        try:
            cand = verifier.precheck(key, payload, self._now_s(), self._unix_s())
            if self.lazy_states and cand.channel == STATE:
                self._keep(callbacks, cand)
                return
            body = verifier.complete(cand, cand.received_s)
        except Rejected:
            return
        self._deliver(callbacks, key, body)

    def _deliver(self, callbacks: list[Callback], key: str, body: bytes) -> None:
        for callback in list(callbacks):
            callback(key, body)

    def _keep(self, callbacks: list[Callback], cand: Candidate) -> None:
        """A state candidate of its key, in stamp order; the same stamp twice is a replay."""
        kept = self._pending.get(cand.logical)
        if kept is None:
            self._pending[cand.logical] = [(cand, callbacks)]
            return
        if any(c.stamp_us == cand.stamp_us for c, _ in kept):
            self.verifier.counters["replayed"] += 1
            return
        kept.append((cand, callbacks))
        if kept[-2][0].stamp_us > cand.stamp_us:
            kept.sort(key=lambda item: item[0].stamp_us)
        if len(kept) > self.max_candidates:
            del kept[0]
            self.verifier.counters["superseded"] += 1

    @property
    def pending(self) -> int:
        """State candidates waiting for `verify_pending`."""
        return sum(len(kept) for kept in self._pending.values())

    def verify_pending(self) -> int:
        """Verify and deliver the newest genuine candidate of every state key (the module
        docstring); returns how many were delivered. A no-op without lazy states."""
        if not self._pending:
            return 0
        pending, self._pending = self._pending, {}
        verifier, now_s, delivered = self.verifier, self._now_s(), 0
        try:
            for kept in pending.values():
                while kept:
                    cand, callbacks = kept.pop()
                    try:
                        body = verifier.complete(cand, now_s)
                    except Rejected:
                        continue
                    verifier.counters["superseded"] += len(kept)
                    kept.clear()
                    self.delivery_delay_s = max(0.0, now_s - cand.received_s)
                    delivered += 1
                    try:
                        self._deliver(callbacks, cand.key, body)
                    except Exception:  # a faulty consumer must not stop the others (as on receipt)
                        self._callback_errors += 1
                        log.exception("bus callback failed for %s", cand.key)
        finally:
            self.delivery_delay_s = 0.0
        return delivered

    def poll(self) -> None:
        """Deliver what the inner bus has received now (if it polls; see ZenohBus.poll)."""
        poll = getattr(self.inner, "poll", None)
        if poll is not None:
            poll()

    def set_roster(self, roster) -> None:
        """Verify against a new roster from now on (after `keys add` / `keys revoke`)."""
        self.verifier.set_roster(roster)

    def close(self) -> None:
        self._pending.clear()
        self.inner.close()
