"""The Zenoh bus: one endpoint (a drone or a ground station) on a Zenoh session.

A ZenohBus opened on its own owns a private session (one agent per process, as on a drone);
opened on a shared `shiner_uav.bus.zenoh_session.ZenohSession` (host mode) it is one of
many endpoints of the process, each with its own publishers, subscriptions and counters.
Callbacks run on the asyncio loop thread, in arrival order per key expression (the session
polls its subscribers' rings). Validation is the job of the layers above (the Verifier of a
secure bus, the NeighbourTable and the message decoders); this layer only bounds memory
(truncation to envelope.MAX_ENVELOPE_BYTES + 1 bytes, at most `max_pending` payloads kept per
subscriber between two polls, the oldest dropped).

Publishers are declared once per key (`put` on a new key declares one; the 16 most recently
used are kept, so a drone crossing cells does not collect publishers), with
CongestionControl.DROP (the latest state matters, a put never blocks the loop) and batching
left to Zenoh (`zenoh_session`: same latency, a quarter of the CPU per put).
"""

from __future__ import annotations

import asyncio
import logging
from collections import OrderedDict
from pathlib import Path
from typing import Any

import zenoh

from shiner_uav.bus.base import BusError, Callback, RxLoss
from shiner_uav.bus.cells import CellGrid
from shiner_uav.bus.keyexpr import validate_swarm
from shiner_uav.bus.routing import StateRouting
from shiner_uav.bus.zenoh_config import DEFAULT_PROFILE, load_zenoh_config, one_line, resolve_zenoh_config
from shiner_uav.bus.zenoh_session import ZenohSession

__all__ = ["ZenohBus", "ZenohSession", "DEFAULT_PROFILE", "load_zenoh_config", "resolve_zenoh_config"]

log = logging.getLogger(__name__)

MAX_PUBLISHERS = 16
"""Publishers kept per endpoint (least recently used undeclared first)."""


class ZenohBus(StateRouting):
    """One endpoint of a drone (`sysid`) or a ground station (`sysid` None) on Zenoh.

    `config_path`: a JSON5 file or a profile name under configs/zenoh/ (default "peer"),
    for a private session; or `session`: a shared ZenohSession of this process (then no
    config_path). `poll_s`: how often a private session takes received samples when nobody
    calls `poll` (default zenoh_session.POLL_S). `loop`: the asyncio loop the callbacks run on (default: the running loop,
    or the session's). `max_pending`: the ring of a private session's subscribers (a shared
    session has its own). `cells`: the cell scheme's grid (None: all-to-all). `rx_loss`:
    probability of dropping each received payload (seeded by `seed`; a test fault).
    Opening a private session blocks briefly (session start and scouting). Own publications
    are never echoed. Close it explicitly (a private session closes with it).
    """

    def __init__(
        self,
        swarm: str,
        sysid: int | None,
        config_path: str | Path | None = None,
        loop: asyncio.AbstractEventLoop | None = None,
        *,
        max_pending: int = 1000,
        rx_loss: float = 0.0,
        seed: int = 0,
        cells: CellGrid | None = None,
        session: ZenohSession | None = None,
        poll_s: float | None = None,
    ) -> None:
        self.swarm = validate_swarm(swarm)
        self.sysid = sysid
        self.counters: dict[str, int] = {
            "published": 0, "received": 0, "received_bytes": 0, "dropped_backlog": 0, "truncated": 0,
            "callback_errors": 0, "rx_dropped": 0,
        }
        self._init_routing(cells, self.counters)
        self._rx_loss = RxLoss(rx_loss, seed)
        self._subs: dict[str, list[Callback]] = {}
        self._publishers: OrderedDict[str, tuple[Any, Any]] = OrderedDict()
        self._closed = False
        if session is None:
            session = ZenohSession(config_path, loop, local_delivery=False, ring_capacity=max_pending,
                                   **({} if poll_s is None else {"poll_s": poll_s}))
            self._owns_session = True
        else:
            if config_path is not None:
                raise BusError("pass either a Zenoh config_path or a shared session, not both")
            if poll_s is not None:
                raise BusError("poll_s belongs to the shared session (open_session(poll_s=...))")
            if loop is not None and loop is not session.loop:
                raise BusError("every endpoint of a shared Zenoh session runs on the session's loop")
            self._owns_session = False
        self.session = session
        self.config_path = session.config_path
        self.token = session._attach(self)
        if self.key is not None:
            try:
                self._publisher_for(self.key)
            except BusError:
                self.close()
                raise

    # -- Bus protocol (publish, subscribe, set_position: shiner_uav.bus.routing) --------
    def _publisher_for(self, key: str) -> tuple[Any, Any]:
        pair = self._publishers.get(key)
        if pair is not None:
            self._publishers.move_to_end(key)
            return pair
        pair = self.session._declare_publishers(key)
        self._publishers[key] = pair
        while len(self._publishers) > MAX_PUBLISHERS:
            _, old = self._publishers.popitem(last=False)
            self._undeclare(old)
        return pair

    @staticmethod
    def _undeclare(pair: tuple[Any, Any]) -> None:
        for publisher in pair:
            if publisher is not None:
                try:
                    publisher.undeclare()
                except zenoh.ZError:
                    pass

    def put(self, key: str, payload: bytes) -> None:
        """Put `payload` on `key` (non-blocking; dropped under congestion): to the network,
        and to the other endpoints of a shared session."""
        if self._closed:
            raise BusError(f"Zenoh bus of {self.swarm}/{self.sysid} is closed")
        remote, local = self._publisher_for(key)
        try:
            remote.put(payload)
            if local is not None and self.session._local_peers():
                local.put(payload, attachment=self.token)
        except zenoh.ZError as exc:
            raise BusError(f"Zenoh publish on {key} failed: {one_line(exc)}") from None
        self.counters["published"] += 1

    def listen(self, key_expr: str, callback: Callback) -> None:
        """Call `callback(key, payload)` on the loop thread for every payload on a key
        matching `key_expr` from any other endpoint (one Zenoh subscriber per distinct
        expression of the session)."""
        if self._closed:
            raise BusError(f"Zenoh bus of {self.swarm}/{self.sysid} is closed")
        callbacks = self._subs.get(key_expr)
        if callbacks is not None:
            callbacks.append(callback)
            return
        self.session._add_target(key_expr, self)
        self._subs[key_expr] = [callback]

    def unlisten(self, key_expr: str, callback: Callback) -> None:
        """Undo one `listen(key_expr, callback)` (nothing if there is none)."""
        callbacks = self._subs.get(key_expr)
        if not callbacks or callback not in callbacks:
            return
        callbacks.remove(callback)
        if not callbacks:
            del self._subs[key_expr]
            self.session._remove_target(key_expr, self)

    def poll(self) -> None:
        """Deliver what has arrived now, on the loop thread, instead of at the next timed poll
        (`ZenohSession.poll_now`)."""
        if not self._closed:
            self.session.poll_now()

    def close(self) -> None:
        """Undeclare this endpoint's publishers and subscriptions (and close a private
        session); idempotent. Pending payloads are discarded."""
        if self._closed:
            return
        self._closed = True
        self.session._detach(self)
        for pair in self._publishers.values():
            self._undeclare(pair)
        self._publishers.clear()
        if self._owns_session:
            self.session.close()

    @property
    def closed(self) -> bool:
        return self._closed

    # -- diagnostics --------------------------------------------------------------------
    def connected_zids(self) -> list[str]:
        """Zenoh ids of the peers and routers this endpoint's session is connected to."""
        return [] if self._closed else self.session.connected_zids()

    # -- called by the session's poll, on the loop thread --------------------------------
    def _admit(self, truncated: bool) -> bool:
        """Count a received payload, and apply the rx-loss fault."""
        if self._closed:
            return False
        if truncated:
            self.counters["truncated"] += 1
        if self._rx_loss.drop():
            self.counters["rx_dropped"] += 1
            return False
        return True

    def _deliver(self, expr: str, key: str, data: bytes) -> None:
        """Hand one payload to the callbacks listening on `expr`."""
        callbacks = self._subs.get(expr)
        if self._closed or not callbacks:
            return
        self.counters["received"] += 1
        self.counters["received_bytes"] += len(data)
        for callback in list(callbacks):
            try:
                callback(key, data)
            except Exception:  # a faulty consumer must not starve the others
                self.counters["callback_errors"] += 1
                log.exception("bus callback failed for %s", key)
