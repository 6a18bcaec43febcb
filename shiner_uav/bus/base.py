"""The bus interface the agent and the ground side code against.

A bus endpoint is bound to one swarm and (for a drone) one sysid. `publish` / `subscribe`
are the neighbour exchange (own state out, others' states in), `set_position` moves them
with the drone under the cell scheme (`shiner_uav.bus.routing`); `put` / `listen` /
`unlisten` carry any key of the scheme (status, commands, acks: `shiner_uav.bus.keyexpr`). Callbacks always run
on the asyncio loop thread (or synchronously, for the in-memory bus without a loop) and
never for the endpoint's own publications. A raw bus delivers payloads as received; a
secure bus (`shiner_uav.bus.secure_bus`) delivers only verified message bodies.
"""

from __future__ import annotations

import random
from typing import Callable, Protocol

Callback = Callable[[str, bytes], None]
"""Called with (key expression, payload bytes) for each received payload."""


class BusError(Exception):
    """The bus cannot be opened or used; the message names the config file or cause."""


class Bus(Protocol):
    """A transport endpoint on ``shiner/<swarm>/**`` (see the module docstring).

    `publish` sends on ``shiner/<swarm>/state/<sysid>`` (all-to-all) or on the state key of
    the drone's cell (``cell/<i>/<j>/state/<sysid>``, after `set_position`); `subscribe`
    callbacks receive the other drones' states: all of them, or those of the cells near the
    drone. `key` is where the next `publish` goes. `listen` expressions of one endpoint
    should not overlap (each delivery is verified once, on the expression that received it).
    """

    counters: dict[str, int]
    key: str | None

    def publish(self, payload: bytes) -> None: ...

    def subscribe(self, callback: Callback) -> None: ...

    def set_position(self, north_m: float, east_m: float) -> None: ...

    def put(self, key: str, payload: bytes) -> None: ...

    def listen(self, key_expr: str, callback: Callback) -> None: ...

    def unlisten(self, key_expr: str, callback: Callback) -> None: ...

    def close(self) -> None: ...


class RxLoss:
    """Seeded random loss of received payloads (the `--fault-bus-rx-loss` fault)."""

    def __init__(self, probability: float = 0.0, seed: int = 0) -> None:
        if not 0.0 <= probability <= 1.0:
            raise BusError(f"rx_loss must be in [0, 1], got {probability}")
        self.probability = float(probability)
        self._rng = random.Random(seed)

    def drop(self) -> bool:
        """Whether to drop the next received payload."""
        return self.probability > 0.0 and self._rng.random() < self.probability
