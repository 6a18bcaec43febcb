"""The Zenoh bus: one Zenoh session per drone, bridged to asyncio.

Zenoh calls subscriber callbacks on its own threads. Those only copy the payload into a
bounded inbox and wake the asyncio loop with `loop.call_soon_threadsafe`; the Bus
callbacks then run on the loop thread, in arrival order. Validation is the job of the
layers above (the Verifier of a secure bus, the NeighbourTable and the message decoders);
this layer only bounds memory: payloads are truncated to envelope.MAX_ENVELOPE_BYTES + 1
bytes (so they are still seen as oversized) and at most `max_pending` payloads wait for the
loop (the rest are dropped and counted, ``dropped_backlog``: a flood costs memory once).

Publishers are declared once per key (`put` on a new key declares one), with
CongestionControl.DROP and express: the latest state matters, a put never blocks the loop.
"""

from __future__ import annotations

import asyncio
import json
import logging
import re
import threading
from collections import deque
from pathlib import Path

import zenoh

from shiner_uav.bus.base import BusError, Callback, RxLoss
from shiner_uav.bus.envelope import MAX_ENVELOPE_BYTES
from shiner_uav.bus.keyexpr import state_key, state_wildcard, validate_swarm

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


_TLS_FILES = ("root_ca_certificate", "listen_certificate", "listen_private_key",
              "connect_certificate", "connect_private_key")
_TLS_SECRETS = ("listen_private_key", "connect_private_key")


def load_zenoh_config(name_or_path: str | Path | None) -> tuple[zenoh.Config, Path]:
    """Parse a Zenoh JSON5 config file; BusError naming the file if it is malformed.

    Relative TLS file paths (transport/link/tls/*) are resolved against the config file's
    directory (the keyring's profiles use them, so a bundle can move); a missing TLS file or
    a private key readable by group or others is refused, naming the file."""
    path = resolve_zenoh_config(name_or_path)
    try:
        config = zenoh.Config.from_file(str(path))
    except zenoh.ZError as exc:
        raise BusError(f"{path}: malformed Zenoh config: {_one_line(exc)}") from None
    for field in _TLS_FILES:
        value = json.loads(config.get_json(f"transport/link/tls/{field}"))
        if not isinstance(value, str):
            continue
        file = Path(value) if Path(value).is_absolute() else (path.parent / value).resolve()
        if not file.is_file():
            raise BusError(f"{path}: transport/link/tls/{field}: file not found: {file}")
        if field in _TLS_SECRETS:
            from shiner_uav.keys.keyring import KeyringError, check_secret_file

            try:
                check_secret_file(file)
            except KeyringError as exc:
                raise BusError(str(exc)) from None
        config.insert_json5(f"transport/link/tls/{field}", json.dumps(str(file)))
    return config, path


class ZenohBus:
    """One Zenoh session of a drone (`sysid`) or a ground station (`sysid` None).

    `config_path`: a JSON5 file or a profile name under configs/zenoh/ (default "peer").
    `loop`: the asyncio loop the callbacks run on (default: the running loop).
    `rx_loss`: probability of dropping each received payload (seeded by `seed`; a test fault).
    Opening blocks briefly (session start and scouting). Own publications are not echoed.
    Close it explicitly: an interpreter exiting with an open session can hang.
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
    ) -> None:
        self.swarm = validate_swarm(swarm)
        self.sysid = sysid
        self.key = state_key(swarm, sysid) if sysid is not None else None
        if loop is None:
            try:
                loop = asyncio.get_running_loop()
            except RuntimeError:
                raise BusError("ZenohBus needs an asyncio loop: pass loop= or open it inside a running loop") from None
        self._loop = loop
        self.counters: dict[str, int] = {
            "published": 0, "received": 0, "dropped_backlog": 0, "truncated": 0, "callback_errors": 0,
            "rx_dropped": 0,
        }
        self._rx_loss = RxLoss(rx_loss, seed)
        self._subs: list[tuple[str, list[Callback], object]] = []
        self._sub_index: dict[str, int] = {}
        self._publishers: dict[str, object] = {}
        self._inbox: deque[tuple[int, str, bytes]] = deque()
        self._lock = threading.Lock()
        self._scheduled = False
        self._max_pending = max_pending
        self._closed = False

        config, self.config_path = load_zenoh_config(config_path)
        try:
            self._session = zenoh.open(config)
        except zenoh.ZError as exc:
            raise BusError(f"cannot open a Zenoh session with {self.config_path}: {_one_line(exc)}") from None
        if self.key is not None:
            try:
                self._publisher_for(self.key)
            except BusError:
                self._session.close()
                raise

    # -- Bus protocol -------------------------------------------------------------------
    def _publisher_for(self, key: str):
        publisher = self._publishers.get(key)
        if publisher is None:
            try:
                publisher = self._session.declare_publisher(
                    key,
                    congestion_control=zenoh.CongestionControl.DROP,  # latest state matters, never block
                    express=True,  # no batching: lower latency for small periodic messages
                )
            except zenoh.ZError as exc:
                raise BusError(f"cannot declare a Zenoh publisher for {key}: {_one_line(exc)}") from None
            self._publishers[key] = publisher
        return publisher

    def publish(self, payload: bytes) -> None:
        """Put `payload` on this drone's state key (non-blocking; dropped under congestion)."""
        if self.key is None:
            raise BusError("a ground-station bus (sysid None) has no state key to publish on")
        self.put(self.key, payload)

    def put(self, key: str, payload: bytes) -> None:
        """Put `payload` on `key` (non-blocking; dropped under congestion)."""
        if self._closed:
            raise BusError(f"Zenoh bus of {self.swarm}/{self.sysid} is closed")
        try:
            self._publisher_for(key).put(payload)  # type: ignore[attr-defined]
        except zenoh.ZError as exc:
            raise BusError(f"Zenoh publish on {key} failed: {_one_line(exc)}") from None
        self.counters["published"] += 1

    def subscribe(self, callback: Callback) -> None:
        """Call `callback(key, payload)` on the loop thread for every other drone's state."""
        self.listen(state_wildcard(self.swarm), callback)

    def listen(self, key_expr: str, callback: Callback) -> None:
        """Call `callback(key, payload)` on the loop thread for every remote payload on a key
        matching `key_expr` (one Zenoh subscriber per distinct expression)."""
        if self._closed:
            raise BusError(f"Zenoh bus of {self.swarm}/{self.sysid} is closed")
        index = self._sub_index.get(key_expr)
        if index is not None:
            self._subs[index][1].append(callback)
            return
        index = len(self._subs)
        try:
            subscriber = self._session.declare_subscriber(
                key_expr, lambda sample, i=index: self._on_sample(i, sample), allowed_origin=zenoh.Locality.REMOTE
            )
        except zenoh.ZError as exc:
            raise BusError(f"cannot declare a Zenoh subscriber on {key_expr}: {_one_line(exc)}") from None
        self._subs.append((key_expr, [callback], subscriber))
        self._sub_index[key_expr] = index

    def close(self) -> None:
        """Undeclare and close the session; idempotent. Pending payloads are discarded."""
        if self._closed:
            return
        self._closed = True
        try:
            for _, _, subscriber in self._subs:
                subscriber.undeclare()  # type: ignore[attr-defined]
            for publisher in self._publishers.values():
                publisher.undeclare()  # type: ignore[attr-defined]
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
    def _on_sample(self, index: int, sample: zenoh.Sample) -> None:
        """Zenoh thread: copy the payload into the inbox and wake the loop once."""
        if self._closed or sample.kind != zenoh.SampleKind.PUT:
            return
        data = sample.payload.to_bytes()
        truncated = len(data) > MAX_ENVELOPE_BYTES
        if truncated:
            data = data[: MAX_ENVELOPE_BYTES + 1]
        key = str(sample.key_expr)
        with self._lock:
            if truncated:
                self.counters["truncated"] += 1
            if self._rx_loss.drop():
                self.counters["rx_dropped"] += 1
                return
            if len(self._inbox) >= self._max_pending:
                self.counters["dropped_backlog"] += 1
                return
            self._inbox.append((index, key, data))
            if self._scheduled:
                return
            self._scheduled = True
        try:
            self._loop.call_soon_threadsafe(self._drain)
        except RuntimeError:  # the loop is closed: nobody is listening any more
            pass

    def _drain(self) -> None:
        """Loop thread: hand every waiting payload to its subscription's callbacks."""
        with self._lock:
            items = list(self._inbox)
            self._inbox.clear()
            self._scheduled = False
        if self._closed:
            return
        for index, key, data in items:
            self.counters["received"] += 1
            for callback in list(self._subs[index][1]):
                try:
                    callback(key, data)
                except Exception:  # a faulty consumer must not starve the others
                    self.counters["callback_errors"] += 1
                    log.exception("bus callback failed for %s", key)
