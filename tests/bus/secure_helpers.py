"""Keys, signers and rosters for the security tests, made in memory (no files)."""

from __future__ import annotations

from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from shiner_uav.bus.clocks import ClockWindow
from shiner_uav.bus.security import BusSecurity, Signer
from shiner_uav.keys.roster import OPERATOR, Roster

UNIX0 = 1_800_000_000.0


def raw_public(key: Ed25519PrivateKey) -> bytes:
    return key.public_key().public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)


class Swarm:
    """Private keys for sysids and the operator, the roster, and signers on a fake clock.

    `clock` is a FakeClock (monotonic); each identity's unix clock is `UNIX0 + clock.now()
    + offset_s[identity]` (a companion whose clock is off has an offset)."""

    def __init__(self, name: str, sysids, clock, offsets: dict | None = None) -> None:
        self.name = name
        self.clock = clock
        self.offsets = dict(offsets or {})
        self.keys = {s: Ed25519PrivateKey.generate() for s in sysids}
        self.keys[OPERATOR] = Ed25519PrivateKey.generate()
        roster = Roster(name)
        for s in sysids:
            roster = roster.with_drone(s, raw_public(self.keys[s]))
        self.roster = roster.with_operator(raw_public(self.keys[OPERATOR]))

    def unix_s(self, who):
        return lambda: UNIX0 + self.clock.now() + self.offsets.get(who, 0.0)

    def signer(self, who, **kw) -> Signer:
        unix = self.unix_s(who)
        return Signer(who, self.keys[who], unix_us=lambda: int(unix() * 1e6), **kw)

    def security(self, who, window: ClockWindow | None = None, **kw) -> BusSecurity:
        return BusSecurity(self.signer(who), self.roster, window=window, **kw)
