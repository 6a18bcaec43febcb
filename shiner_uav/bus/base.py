"""The bus interface the agent codes against: publish own state, hear everyone else's."""

from __future__ import annotations

from typing import Callable, Protocol

Callback = Callable[[str, bytes], None]
"""Called with (key expression, payload bytes) for each received state payload."""


class BusError(Exception):
    """The bus cannot be opened or used; the message names the config file or cause."""


class Bus(Protocol):
    """A neighbour-exchange transport bound to one swarm and one sysid.

    `publish` sends on ``shiner/<swarm>/state/<sysid>``; `subscribe` callbacks receive every
    other drone's payloads on ``shiner/<swarm>/state/*`` (never this bus's own publications),
    always on the asyncio loop thread (or synchronously, for the in-memory bus without a loop).
    Payloads are delivered raw: validate them with a NeighbourTable.
    """

    counters: dict[str, int]

    def publish(self, payload: bytes) -> None: ...

    def subscribe(self, callback: Callback) -> None: ...

    def close(self) -> None: ...
