"""Opening the ground side of the swarm bus: an operator session (signs commands) or a listener.

An operator session signs with the operator key. Decided: a ground session is short-lived (one
`shiner-uav swarm go` signs a few messages and exits) and the next one may start seconds later,
so its signing stamps are persisted on every signature and the next session starts just above
the last one used. (The keyring's own floor, made for long-running agents that persist every
10 s, adds 12 s per start: a quick go, hold, resume, land would run the operator's stamps ahead
of its clock by tens of seconds, and past the receivers' lead window they count as ``early``.)

A listener (preflight) verifies with the roster of a keyring and never signs.
"""

from __future__ import annotations

from typing import Any

from shiner_uav.bus import open_bus
from shiner_uav.bus.endpoints import GroundStation
from shiner_uav.bus.security import BusSecurity, Signer
from shiner_uav.keys.keyring import PERSIST_EVERY_S, STAMP_MARGIN_S, Keyring
from shiner_uav.keys.roster import OPERATOR

LISTENER = "listener"
"""The identity of a listen-only endpoint's throwaway signer (never in a roster, never signs)."""


def operator_security(ring: Keyring) -> BusSecurity:
    """The operator's BusSecurity from `ring`, every stamp persisted (see the module docstring);
    KeyringError naming the file if the operator key is missing, too open or not the roster's."""
    key = ring.secret_key(OPERATOR)
    margin_us = int((PERSIST_EVERY_S + STAMP_MARGIN_S) * 1e6)
    floor = ring.stamp_floor_us(OPERATOR)
    last_us = floor - margin_us if floor > 0 else 0
    signer = Signer(OPERATOR, key, floor_us=last_us + 1, persist=lambda us: ring.save_stamp(OPERATOR, us),
                    persist_every_s=0.0)
    return BusSecurity(signer, ring.roster())


def listener_security(ring: Keyring) -> BusSecurity:
    """Verify against `ring`'s roster without any secret key (a throwaway signer that never signs)."""
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    return BusSecurity(Signer(LISTENER, Ed25519PrivateKey.generate()), ring.roster(), verify_rate_hz=200.0)


def open_station(kind: str, swarm: str, security: BusSecurity | None, *, config_path: Any = None,
                 network: Any = None, now_s: Any = None, unix_s: Any = None,
                 staleness_s: float = 2.0) -> GroundStation:
    """A GroundStation on a new bus endpoint (sysid None); `kind` "zenoh" or "memory" (tests).
    BusError naming the cause if the bus cannot be opened."""
    import time

    now_s = now_s or time.monotonic
    unix_s = unix_s or time.time
    bus = open_bus(kind, swarm, None, config_path=config_path, network=network, security=security,
                   now_s=now_s, unix_s=unix_s)
    return GroundStation(bus, swarm, now_s=now_s, unix_s=unix_s, staleness_s=staleness_s)
