"""The roster: a swarm's public keys (one Ed25519 key per sysid, one operator key), as data.

The roster is what every drone and ground station verifies against; it holds no secret. Its
file is TOML (written and read only by `shiner_uav.keys.keyring`)::

    format = 1
    swarm = "alpha"
    [operator]
    public_key = "<base64 of 32 bytes>"
    revoked = false
    [drones.3]
    public_key = "<base64 of 32 bytes>"
    revoked = false

A revoked entry stays in the roster (so its messages are counted as ``revoked``, not
``unknown_sender``, and the sysid is not silently reused). Pure: text in, data out.
"""

from __future__ import annotations

import base64
import binascii
from dataclasses import dataclass, field, replace

from shiner_uav.bus.keyexpr import MAX_SYSID, MIN_SYSID, validate_swarm

ROSTER_FORMAT = 1
OPERATOR = "operator"
PUBLIC_KEY_BYTES = 32


class RosterError(ValueError):
    """A roster that cannot be used; the message names the entry."""


@dataclass(frozen=True)
class RosterEntry:
    """One identity's public key (raw 32 bytes) and whether it is revoked."""

    public_key: bytes
    revoked: bool = False


@dataclass(frozen=True)
class Roster:
    """A swarm's public keys: `drones` by sysid, and the `operator`'s (None if not set)."""

    swarm: str
    drones: dict[int, RosterEntry] = field(default_factory=dict)
    operator: RosterEntry | None = None

    def entry(self, sender: int | str) -> RosterEntry | None:
        """The entry of a sysid, or of "operator"."""
        return self.operator if sender == OPERATOR else self.drones.get(sender)  # type: ignore[arg-type]

    def active_key(self, sender: int | str) -> bytes | None:
        """The public key of `sender` if it is in the roster and not revoked."""
        entry = self.entry(sender)
        return None if entry is None or entry.revoked else entry.public_key

    def with_drone(self, sysid: int, public_key: bytes) -> Roster:
        """A copy with sysid's key set (added, or replaced and un-revoked)."""
        _check_key(public_key, f"sysid {sysid}")
        return replace(self, drones={**self.drones, sysid: RosterEntry(bytes(public_key))})

    def with_operator(self, public_key: bytes) -> Roster:
        """A copy with the operator key set (added or replaced)."""
        _check_key(public_key, OPERATOR)
        return replace(self, operator=RosterEntry(bytes(public_key)))

    def revoked(self, sender: int | str) -> Roster:
        """A copy with `sender` (a sysid or "operator") revoked; RosterError if absent."""
        entry = self.entry(sender)
        if entry is None:
            raise RosterError(f"{_name(sender)} is not in the roster of swarm {self.swarm!r}")
        if sender == OPERATOR:
            return replace(self, operator=replace(entry, revoked=True))
        return replace(self, drones={**self.drones, sender: replace(entry, revoked=True)})  # type: ignore[dict-item]

    def to_toml_dict(self) -> dict:
        """The roster as a TOML-ready dict (tomli_w.dumps of it is the roster file)."""
        out: dict = {"format": ROSTER_FORMAT, "swarm": self.swarm}
        if self.operator is not None:
            out["operator"] = _entry_dict(self.operator)
        out["drones"] = {str(s): _entry_dict(e) for s, e in sorted(self.drones.items())}
        return out


def _name(sender: int | str) -> str:
    return OPERATOR if sender == OPERATOR else f"sysid {sender}"


def _entry_dict(entry: RosterEntry) -> dict:
    return {"public_key": base64.b64encode(entry.public_key).decode(), "revoked": entry.revoked}


def _check_key(public_key: bytes, who: str) -> None:
    if not isinstance(public_key, (bytes, bytearray)) or len(public_key) != PUBLIC_KEY_BYTES:
        raise RosterError(f"{who}: a public key is {PUBLIC_KEY_BYTES} bytes")


def _parse_entry(table: object, who: str, where: str) -> RosterEntry:
    if not isinstance(table, dict):
        raise RosterError(f"{where}: [{who}] must be a table")
    unknown = set(table) - {"public_key", "revoked"}
    if unknown:
        raise RosterError(f"{where}: [{who}] unknown key {sorted(unknown)[0]!r}")
    text = table.get("public_key")
    if not isinstance(text, str):
        raise RosterError(f"{where}: [{who}] public_key missing or not a string")
    try:
        raw = base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError):
        raise RosterError(f"{where}: [{who}] public_key is not base64") from None
    if len(raw) != PUBLIC_KEY_BYTES:
        raise RosterError(f"{where}: [{who}] public_key is {len(raw)} bytes, expected {PUBLIC_KEY_BYTES}")
    revoked = table.get("revoked", False)
    if not isinstance(revoked, bool):
        raise RosterError(f"{where}: [{who}] revoked must be true or false")
    return RosterEntry(raw, revoked)


def roster_from_toml_dict(data: dict, where: str = "roster") -> Roster:
    """Parse a roster dict (tomllib output); RosterError naming the offending entry."""
    if data.get("format") != ROSTER_FORMAT:
        raise RosterError(f"{where}: format must be {ROSTER_FORMAT}, got {data.get('format')!r}")
    unknown = set(data) - {"format", "swarm", "operator", "drones"}
    if unknown:
        raise RosterError(f"{where}: unknown key {sorted(unknown)[0]!r}")
    try:
        swarm = validate_swarm(data.get("swarm"))  # type: ignore[arg-type]
    except ValueError as exc:
        raise RosterError(f"{where}: {exc}") from None
    operator = _parse_entry(data["operator"], OPERATOR, where) if "operator" in data else None
    drones_table = data.get("drones", {})
    if not isinstance(drones_table, dict):
        raise RosterError(f"{where}: [drones] must be a table")
    drones: dict[int, RosterEntry] = {}
    for text, table in drones_table.items():
        if not text.isdigit() or not MIN_SYSID <= int(text) <= MAX_SYSID or text != str(int(text)):
            raise RosterError(f"{where}: [drones.{text}] is not a sysid {MIN_SYSID}..{MAX_SYSID}")
        drones[int(text)] = _parse_entry(table, f"drones.{text}", where)
    return Roster(swarm, drones, operator)


def parse_sysids(text: str) -> list[int]:
    """``"1-20"``, ``"3"``, ``"1,4,7-9"`` -> sorted distinct sysids; ValueError naming the bad part."""
    out: set[int] = set()
    for part in str(text).split(","):
        part = part.strip()
        lo, dash, hi = part.partition("-")
        if not lo.isdigit() or (dash and not hi.isdigit()):
            raise ValueError(f"bad sysid range {part!r} (e.g. 1-20 or 1,4,7-9)")
        a, b = int(lo), int(hi or lo)
        if not MIN_SYSID <= a <= b <= MAX_SYSID:
            raise ValueError(f"bad sysid range {part!r}: sysids are {MIN_SYSID}..{MAX_SYSID}, low to high")
        out.update(range(a, b + 1))
    return sorted(out)
