"""A Bus that signs on publish and verifies on receive: the security layer of the bus.

Wraps any raw bus (Zenoh, memory). `publish` / `put` wrap the message in a signed envelope
(security.Signer); every received payload goes through the Verifier before any callback
sees it, so the neighbour table, the command handler and the ground station only ever get
genuine message bodies (the bytes of `shiner_uav.bus.wire` / `messages`). The agent keeps
its code: `bus.publish(encode_state(msg))`, `bus.subscribe(cb)`, `table.offer(key, body, ...)`.
"""

from __future__ import annotations

import time
from typing import Callable

from shiner_uav.bus.base import Bus, Callback
from shiner_uav.bus.keyexpr import state_key, state_wildcard, validate_swarm
from shiner_uav.bus.security import BusSecurity, Rejected, Verifier


class SecureBus:
    """Signed messages over `inner` (see the module docstring).

    `now_s` / `unix_s`: the receiver's monotonic and unix clocks, read at each receive
    (injected for fake-clock tests). `counters`: the inner bus's counters plus ``verified``,
    ``rejected`` (all refusals) and one ``rejected_<reason>`` per reason.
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
        self._listeners: dict[str, list[Callback]] = {}

    @property
    def counters(self) -> dict[str, int]:
        out = dict(self.inner.counters)
        sec = self.verifier.counters
        out["verified"] = sec["verified"]
        out["rejected"] = self.verifier.rejected_total()
        out["decimated"] = sec["decimated"]
        out.update({f"rejected_{k}": v for k, v in sec.items() if k not in ("verified", "decimated")})
        return out

    def publish(self, payload: bytes) -> None:
        """Sign `payload` and send it on this drone's state key."""
        if self.sysid is None:
            from shiner_uav.bus.base import BusError

            raise BusError("a ground-station bus (sysid None) has no state key to publish on")
        self.put(state_key(self.swarm, self.sysid), payload)

    def put(self, key: str, payload: bytes) -> None:
        """Sign `payload` for `key` and send it."""
        assert self.signer is not None
        self.inner.put(key, self.signer.sign(key, bytes(payload)))

    def subscribe(self, callback: Callback) -> None:
        """`callback(key, body)` for every verified state of another drone."""
        self.listen(state_wildcard(self.swarm), callback)

    def listen(self, key_expr: str, callback: Callback) -> None:
        """`callback(key, body)` for every verified message on a key matching `key_expr`."""
        callbacks = self._listeners.get(key_expr)
        if callbacks is not None:
            callbacks.append(callback)
            return
        self._listeners[key_expr] = [callback]
        self.inner.listen(key_expr, lambda key, payload, expr=key_expr: self._receive(expr, key, payload))

    def _receive(self, expr: str, key: str, payload: bytes) -> None:
        try:
            body = self.verifier.verify(key, payload, self._now_s(), self._unix_s())
        except Rejected:
            return
        for callback in list(self._listeners[expr]):
            callback(key, body)

    def set_roster(self, roster) -> None:
        """Verify against a new roster from now on (after `keys add` / `keys revoke`)."""
        self.verifier.set_roster(roster)

    def close(self) -> None:
        self.inner.close()
