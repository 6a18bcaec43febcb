"""The Zenoh bus: one Zenoh session per drone, bridged to asyncio.

Zenoh calls subscriber callbacks on its own threads. Those only copy the payload into a
bounded inbox and wake the asyncio loop with `loop.call_soon_threadsafe`; the Bus
callbacks then run on the loop thread, in arrival order. Validation is the
NeighbourTable's job; this layer only bounds memory (payloads truncated to
MAX_PAYLOAD_BYTES + 1 bytes, so they are still seen as oversized, and at most
`max_pending` payloads waiting for the loop).
"""

from __future__ import annotations

import asyncio
import logging
import re
import threading
from collections import deque
from pathlib import Path

import zenoh

from shiner_uav.bus.base import BusError, Callback
from shiner_uav.bus.wire import MAX_PAYLOAD_BYTES, state_key, state_wildcard, validate_swarm

log = logging.getLogger(__name__)

DEFAULT_PROFILE = "peer"
"""configs/zenoh/peer.json5: peer mode with multicast scouting."""

_RUST_LOCATION = re.compile(r"\s+at /\S+?\.rs:\d+\.?")


def resolve_zenoh_config(name_or_path: str | Path | None) -> Path:
    """A JSON5 path as given, or NAME resolved to configs/zenoh/NAME.json5 (None: "peer")."""
    from shiner_uav.config import config_dir

    if name_or_path is None:
        name_or_path = DEFAULT_PROFILE
    path = Path(name_or_path)
    if path.suffix or path.parent != Path("."):
        if not path.is_file():
            raise BusError(f"Zenoh config file not found: {path}")
        return path
    named = config_dir() / "zenoh" / f"{name_or_path}.json5"
    if not named.is_file():
        known = sorted(p.stem for p in (config_dir() / "zenoh").glob("*.json5"))
        raise BusError(f"unknown Zenoh profile {str(name_or_path)!r} (known: {', '.join(known) or 'none'})")
    return named


def _one_line(exc: BaseException) -> str:
    """A Zenoh error as one line, without the Rust source locations."""
    return " ".join(_RUST_LOCATION.sub("", str(exc)).split())


def load_zenoh_config(name_or_path: str | Path | None) -> tuple[zenoh.Config, Path]:
    """Parse a Zenoh JSON5 config file; BusError naming the file if it is malformed."""
    path = resolve_zenoh_config(name_or_path)
    try:
        return zenoh.Config.from_file(str(path)), path
    except zenoh.ZError as exc:
        raise BusError(f"{path}: malformed Zenoh config: {_one_line(exc)}") from None


class ZenohBus:
    """Publishes on ``shiner/<swarm>/state/<sysid>``, hears ``shiner/<swarm>/state/*``.

    `config_path`: a JSON5 file or a profile name under configs/zenoh/ (default "peer").
    `loop`: the asyncio loop the subscribe callbacks run on (default: the running loop).
    Opening blocks briefly (session start and scouting). Own publications are not echoed.
    """

    def __init__(
        self,
        swarm: str,
        sysid: int,
        config_path: str | Path | None = None,
        loop: asyncio.AbstractEventLoop | None = None,
        *,
        max_pending: int = 1000,
    ) -> None:
        self.swarm = validate_swarm(swarm)
        self.sysid = sysid
        self.key = state_key(swarm, sysid)
        if loop is None:
            try:
                loop = asyncio.get_running_loop()
            except RuntimeError:
                raise BusError("ZenohBus needs an asyncio loop: pass loop= or open it inside a running loop") from None
        self._loop = loop
        self.counters: dict[str, int] = {
            "published": 0, "received": 0, "dropped_backlog": 0, "truncated": 0, "callback_errors": 0,
        }
        self._callbacks: list[Callback] = []
        self._inbox: deque[tuple[str, bytes]] = deque()
        self._lock = threading.Lock()
        self._scheduled = False
        self._max_pending = max_pending
        self._closed = False

        config, self.config_path = load_zenoh_config(config_path)
        try:
            self._session = zenoh.open(config)
        except zenoh.ZError as exc:
            raise BusError(f"cannot open a Zenoh session with {self.config_path}: {_one_line(exc)}") from None
        try:
            self._publisher = self._session.declare_publisher(
                self.key,
                congestion_control=zenoh.CongestionControl.DROP,  # latest state matters, never block
                express=True,  # no batching: lower latency for small periodic messages
            )
            self._subscriber = self._session.declare_subscriber(
                state_wildcard(swarm), self._on_sample, allowed_origin=zenoh.Locality.REMOTE
            )
        except zenoh.ZError as exc:
            self._session.close()
            raise BusError(f"cannot declare Zenoh publisher/subscriber for {self.key}: {_one_line(exc)}") from None

    # -- Bus protocol -------------------------------------------------------------------
    def publish(self, payload: bytes) -> None:
        """Put `payload` on this drone's state key (non-blocking; dropped under congestion)."""
        if self._closed:
            raise BusError(f"Zenoh bus {self.key} is closed")
        try:
            self._publisher.put(payload)
        except zenoh.ZError as exc:
            raise BusError(f"Zenoh publish on {self.key} failed: {_one_line(exc)}") from None
        self.counters["published"] += 1

    def subscribe(self, callback: Callback) -> None:
        """Call `callback(key, payload)` on the loop thread for every other drone's payload."""
        self._callbacks.append(callback)

    def close(self) -> None:
        """Undeclare and close the session; idempotent. Pending payloads are discarded."""
        if self._closed:
            return
        self._closed = True
        try:
            self._subscriber.undeclare()
            self._publisher.undeclare()
        except zenoh.ZError:
            pass
        self._session.close()

    # -- diagnostics --------------------------------------------------------------------
    def connected_zids(self) -> list[str]:
        """Zenoh ids of the peers and routers this session is connected to."""
        if self._closed:
            return []
        info = self._session.info
        return [str(z) for z in info.peers_zid()] + [str(z) for z in info.routers_zid()]

    # -- the thread bridge --------------------------------------------------------------
    def _on_sample(self, sample: zenoh.Sample) -> None:
        """Zenoh thread: copy the payload into the inbox and wake the loop once."""
        if self._closed or sample.kind != zenoh.SampleKind.PUT:
            return
        data = sample.payload.to_bytes()
        if len(data) > MAX_PAYLOAD_BYTES:
            data = data[: MAX_PAYLOAD_BYTES + 1]
            truncated = True
        else:
            truncated = False
        key = str(sample.key_expr)
        with self._lock:
            if truncated:
                self.counters["truncated"] += 1
            if len(self._inbox) >= self._max_pending:
                self.counters["dropped_backlog"] += 1
                return
            self._inbox.append((key, data))
            if self._scheduled:
                return
            self._scheduled = True
        try:
            self._loop.call_soon_threadsafe(self._drain)
        except RuntimeError:  # the loop is closed: nobody is listening any more
            pass

    def _drain(self) -> None:
        """Loop thread: hand every waiting payload to the callbacks."""
        with self._lock:
            items = list(self._inbox)
            self._inbox.clear()
            self._scheduled = False
        if self._closed:
            return
        for key, data in items:
            self.counters["received"] += 1
            for callback in list(self._callbacks):
                try:
                    callback(key, data)
                except Exception:  # a faulty consumer must not starve the others
                    self.counters["callback_errors"] += 1
                    log.exception("bus callback failed for %s", key)
