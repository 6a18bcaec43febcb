"""The exchange between drones and the ground: wire format, keys, signatures, buses.

`keyexpr`, `wire`, `messages`, `envelope`, `clocks` and `neighbours` are pure (no zenoh, no
asyncio); `security` adds Ed25519 (cryptography); only `zenoh_bus` / `zenoh_session` import
zenoh, and only when a Zenoh bus is opened. `endpoints` has the typed API of the agent and the
ground station. `cells` / `routing`: the spatially partitioned state keys (issue 12);
`open_session`: one Zenoh session shared by many agents of a process (host mode).
"""

from __future__ import annotations

import time
from typing import Any, Callable

from shiner_uav.bus.base import Bus, BusError, Callback
from shiner_uav.bus.cells import CellGrid, cell_grid
from shiner_uav.bus.memory import MemoryBus, MemoryNetwork
from shiner_uav.bus.neighbours import Neighbour, NeighbourTable
from shiner_uav.bus.security import BusSecurity, warn_insecure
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
    "validate_swarm", "open_bus", "open_session", "BusSecurity", "CellGrid", "cell_grid",
]


def open_bus(
    kind: str,
    swarm: str,
    sysid: int | None,
    *,
    config_path: Any = None,
    loop: Any = None,
    network: MemoryNetwork | None = None,
    security: BusSecurity | None = None,
    rx_loss: float = 0.0,
    seed: int = 0,
    now_s: Callable[[], float] = time.monotonic,
    unix_s: Callable[[], float] = time.time,
    cells: CellGrid | None = None,
    session: Any = None,
    poll_s: float | None = None,
    lazy_states: bool = False,
) -> Bus:
    """Open a bus endpoint for `sysid` (None: a ground station).

    kind "zenoh" (config_path: JSON5 file or profile name, default configs/zenoh/peer.json5;
    loop: the asyncio loop callbacks run on, default the running one) or "memory" (network:
    the MemoryNetwork to join; required). `security`: a secure BusSecurity (from
    `shiner_uav.keys.keyring.Keyring.bus_security`) signs and verifies everything; None or
    `BusSecurity.insecure()` keeps unsigned messages and logs a loud warning. `rx_loss`:
    probability of dropping each received payload, seeded by `seed` (a test fault).
    `now_s` / `unix_s`: the receiver's clocks for verification (fake-clock tests).
    `cells`: the cell scheme's grid (`cell_grid(cell_m, radius_m, margin_m)`; None, or
    cell_m = 0, keeps today's all-to-all ``state/<sysid>``); then call
    ``bus.set_position(north_m, east_m)`` before each publish. `session`: a shared
    ZenohSession of this process (`open_session`, host mode) instead of a private session
    (then no config_path; kind "zenoh" only). `poll_s`: a private Zenoh session's timed
    poll of received samples (default 50 ms); a caller that calls ``bus.poll()`` itself
    at its own ticks sets it longer, so the loop wakes once for both (ignored with a
    shared `session`, which keeps its own timed poll). `lazy_states`
    (secure buses): states are delivered by ``bus.verify_pending()``, each key's newest
    genuine one, their signatures checked only then (`shiner_uav.bus.secure_bus`).
    """
    if kind == "zenoh":
        from shiner_uav.bus.zenoh_bus import ZenohBus

        raw: Bus = ZenohBus(swarm, sysid, config_path, loop, rx_loss=rx_loss, seed=seed,
                            cells=None if security is not None and security.secure else cells, session=session,
                            poll_s=poll_s if session is None else None)  # a shared session polls on its own
    elif kind == "memory":
        if network is None:
            raise BusError("a memory bus needs network=MemoryNetwork(...)")
        if session is not None:
            raise BusError("a shared session is for Zenoh buses; a memory bus joins its network")
        raw = MemoryBus(network, swarm, sysid, rx_loss=rx_loss, seed=seed,
                        cells=None if security is not None and security.secure else cells)
    else:
        raise BusError(f"unknown bus kind {kind!r} (known: zenoh, memory)")
    if security is None or not security.secure:
        warn_insecure(swarm, "ground station" if sysid is None else f"sysid {sysid}")
        return raw
    from shiner_uav.bus.secure_bus import SecureBus

    return SecureBus(raw, swarm, sysid, security, now_s=now_s, unix_s=unix_s, cells=cells, lazy_states=lazy_states)


def open_session(config_path: Any = None, loop: Any = None, *, poll_s: float | None = None) -> Any:
    """One Zenoh session for many agents of this process (host mode): pass it to
    ``open_bus("zenoh", swarm, sysid, session=...)`` for each agent, and close it at the end
    (it closes their buses). `config_path`: JSON5 file or profile name (default "peer");
    `loop`: the asyncio loop of every agent (default: the running one); `poll_s`: how often
    the loop takes received samples (default zenoh_session.POLL_S, 50 ms)."""
    from shiner_uav.bus.zenoh_session import POLL_S, ZenohSession

    return ZenohSession(config_path, loop, poll_s=POLL_S if poll_s is None else poll_s)
