"""The neighbour exchange between drones: wire format, neighbour table, buses.

`wire` and `neighbours` are pure (no zenoh, no asyncio); only `zenoh_bus` imports zenoh,
and only when a Zenoh bus is opened.
"""

from __future__ import annotations

from typing import Any

from shiner_uav.bus.base import Bus, BusError, Callback
from shiner_uav.bus.memory import MemoryBus, MemoryNetwork
from shiner_uav.bus.neighbours import Neighbour, NeighbourTable
from shiner_uav.bus.wire import (
    MAX_PAYLOAD_BYTES,
    WIRE_VERSION,
    FlightState,
    StateMessage,
    WireError,
    WireLimits,
    decode_state,
    encode_state,
    state_key,
    state_wildcard,
    sysid_from_key,
    validate_swarm,
)

__all__ = [
    "Bus", "BusError", "Callback", "MemoryBus", "MemoryNetwork", "Neighbour", "NeighbourTable",
    "MAX_PAYLOAD_BYTES", "WIRE_VERSION", "FlightState", "StateMessage", "WireError", "WireLimits",
    "decode_state", "encode_state", "state_key", "state_wildcard", "sysid_from_key",
    "validate_swarm", "open_bus",
]


def open_bus(
    kind: str,
    swarm: str,
    sysid: int,
    *,
    config_path: Any = None,
    loop: Any = None,
    network: MemoryNetwork | None = None,
) -> Bus:
    """Open a bus: kind "zenoh" (config_path: JSON5 file, default configs/zenoh/peer.json5;
    loop: the asyncio loop callbacks run on, default the running one) or "memory"
    (network: the MemoryNetwork to join; required)."""
    if kind == "zenoh":
        from shiner_uav.bus.zenoh_bus import ZenohBus

        return ZenohBus(swarm, sysid, config_path, loop)
    if kind == "memory":
        if network is None:
            raise BusError("a memory bus needs network=MemoryNetwork(...)")
        return MemoryBus(network, swarm, sysid)
    raise BusError(f"unknown bus kind {kind!r} (known: zenoh, memory)")
