"""The key scheme of the swarm bus: the one place Zenoh key expressions are built and parsed.

Scheme 2 (KEY_SCHEME = 2), every key under ``shiner/<swarm>/``:

=============================================  ==========================================  =========
key                                            what is put there                           signed by
=============================================  ==========================================  =========
``shiner/<swarm>/state/<sysid>``               StateMessage, 5 Hz, all-to-all (cell_m 0)   sysid
``shiner/<swarm>/cell/<i>/<j>/state/<sysid>``  StateMessage, 5 Hz, spatially partitioned   sysid
``shiner/<swarm>/status/<sysid>``              StatusMessage, 1 Hz, for ``swarm status``   sysid
``shiner/<swarm>/cmd/<kind>``                  SwarmCommand (go, hold, resume, land, rtl)  operator
``shiner/<swarm>/ack/<sysid>``                 CommandAck, one per command and vehicle     sysid
=============================================  ==========================================  =========

`<sysid>` is canonical decimal 1..255 (no leading zero), `<kind>` one of COMMAND_KINDS.
Scheme 1 was the same without the ``cell`` keys; a scheme-1 key means the same in scheme 2.

The cell keys (issue 12): with a cell size ``cell_m`` (>= the neighbour radius r), a drone at
(north_m, east_m) in the shared swarm frame publishes its state on cell
(i, j) = (floor(north_m / cell_m), floor(east_m / cell_m)); `<i>` and `<j>` are canonical
signed decimals (``0``, ``-3``; no ``+``, no leading zero, no ``-0``), at most
MAX_CELL_INDEX in magnitude. A receiver subscribes to ``cell/<i>/<j>/state/*`` of the cells
near it (`shiner_uav.bus.cells`), so its traffic grows with its neighbours, not with the
swarm. Every drone of a swarm must use the same scheme and the same cell_m.

`parse_key` returns the same `BusKey` (channel + sysid or kind) for every scheme: a state on
``cell/3/-1/state/7`` parses as channel ``state``, sysid 7 (its `cell` (3, -1) is there to
read, and left out of equality), so consumers never split keys themselves. `BusKey.logical`
is the scheme-1 text of a key (the replay windows of `shiner_uav.bus.security` are kept per
logical key, so a sender's stamps must rise across the cells it crosses, while the
signature still covers the full key, cell included). The transport ACL
(shiner_uav.keys.zenoh_profiles) and the signature layer (shiner_uav.bus.security) both
take their keys from this module.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from functools import lru_cache

from shiner_uav.bus.errors import WireError

KEY_SCHEME = 2
"""Bumped when the layout of keys changes; `parse_key` knows every scheme it accepts
(1: state/status/cmd/ack; 2: plus the spatial ``cell/<i>/<j>/state/<sysid>``)."""

KEY_PREFIX = "shiner"
MIN_SYSID = 1
MAX_SYSID = 255
"""MAVLink system ids: 1..255 (0 is broadcast and never a vehicle)."""

STATE = "state"
STATUS = "status"
CMD = "cmd"
ACK = "ack"
CELL = "cell"
MAX_CELL_INDEX = 1_000_000
"""Largest |i|, |j| of a cell (positions are bounded far below this: WireLimits.max_range_m)."""
CHANNELS = (STATE, STATUS, CMD, ACK)
PER_VEHICLE = (STATE, STATUS, ACK)
"""Channels whose last chunk is the sender's sysid (signed with that sysid's key)."""

COMMAND_KINDS = ("go", "hold", "resume", "land", "rtl")

_FORBIDDEN_SWARM_CHARS = set("/*$#?")
_SYSID_TEXT = re.compile(r"[1-9][0-9]{0,2}")
_CELL_TEXT = re.compile(r"0|-?[1-9][0-9]{0,6}")
MAX_SWARM_LEN = 64


@dataclass(frozen=True)
class BusKey:
    """A parsed key: the swarm, the channel, and the sysid (per-vehicle channels) or the
    command kind (``cmd``)."""

    swarm: str
    channel: str
    sysid: int | None = None
    kind: str | None = None
    cell: tuple[int, int] | None = field(default=None, compare=False)
    """(i, j) of a ``cell/<i>/<j>/state/<sysid>`` key, None otherwise (not part of equality)."""

    @property
    def sender(self) -> int | str:
        """Who must have signed a message on this key: a sysid, or "operator" for commands."""
        return "operator" if self.channel == CMD else self.sysid  # type: ignore[return-value]

    @property
    def logical(self) -> str:
        """The scheme-1 text of this key (``shiner/<swarm>/state/<sysid>`` for a cell key too)."""
        return f"{KEY_PREFIX}/{self.swarm}/{self.channel}/{self.kind if self.channel == CMD else self.sysid}"


def validate_swarm(swarm: str) -> str:
    """Return `swarm` if usable as one key-expression chunk, else raise ValueError naming it."""
    if not isinstance(swarm, str) or not swarm:
        raise ValueError(f"invalid swarm name {swarm!r}: must be a non-empty string")
    bad = sorted(set(swarm) & _FORBIDDEN_SWARM_CHARS)
    if bad:
        raise ValueError(f"invalid swarm name {swarm!r}: must not contain {' '.join(bad)}")
    if any(ch.isspace() or not ch.isprintable() for ch in swarm):
        raise ValueError(f"invalid swarm name {swarm!r}: must not contain whitespace or control characters")
    if len(swarm) > MAX_SWARM_LEN:
        raise ValueError(f"invalid swarm name {swarm[:16]!r}...: longer than {MAX_SWARM_LEN} characters")
    return swarm


def validate_sysid(sysid: int) -> int:
    """Return `sysid` if it is an int 1..255, else raise ValueError naming it."""
    if isinstance(sysid, bool) or not isinstance(sysid, int) or not MIN_SYSID <= sysid <= MAX_SYSID:
        raise ValueError(f"invalid sysid {sysid!r}: must be an integer {MIN_SYSID}..{MAX_SYSID}")
    return sysid


def validate_kind(kind: str) -> str:
    """Return `kind` if it is a command kind, else raise ValueError listing the kinds."""
    if kind not in COMMAND_KINDS:
        raise ValueError(f"invalid command kind {kind!r}: one of {', '.join(COMMAND_KINDS)}")
    return kind


def _vehicle_key(swarm: str, channel: str, sysid: int) -> str:
    return f"{KEY_PREFIX}/{validate_swarm(swarm)}/{channel}/{validate_sysid(sysid)}"


def state_key(swarm: str, sysid: int) -> str:
    """``shiner/<swarm>/state/<sysid>``: where a drone publishes its state."""
    return _vehicle_key(swarm, STATE, sysid)


def status_key(swarm: str, sysid: int) -> str:
    """``shiner/<swarm>/status/<sysid>``: a drone's 1 Hz status."""
    return _vehicle_key(swarm, STATUS, sysid)


def ack_key(swarm: str, sysid: int) -> str:
    """``shiner/<swarm>/ack/<sysid>``: a drone's acknowledgements of commands."""
    return _vehicle_key(swarm, ACK, sysid)


def cmd_key(swarm: str, kind: str) -> str:
    """``shiner/<swarm>/cmd/<kind>``: the operator's swarm commands."""
    return f"{KEY_PREFIX}/{validate_swarm(swarm)}/{CMD}/{validate_kind(kind)}"


def channel_wildcard(swarm: str, channel: str) -> str:
    """``shiner/<swarm>/<channel>/*``: every key of one channel."""
    if channel not in CHANNELS:
        raise ValueError(f"unknown channel {channel!r}: one of {', '.join(CHANNELS)}")
    return f"{KEY_PREFIX}/{validate_swarm(swarm)}/{channel}/*"


def state_wildcard(swarm: str) -> str:
    """``shiner/<swarm>/state/*``: every drone's state."""
    return channel_wildcard(swarm, STATE)


def swarm_wildcard(swarm: str) -> str:
    """``shiner/<swarm>/**``: everything of one swarm (monitors, the attack test)."""
    return f"{KEY_PREFIX}/{validate_swarm(swarm)}/**"


def own_keys(swarm: str, sysid: int) -> tuple[str, str, str]:
    """Sysid `sysid`'s own scheme-1 keys: its state, status and ack keys."""
    return state_key(swarm, sysid), status_key(swarm, sysid), ack_key(swarm, sysid)


def own_key_exprs(swarm: str, sysid: int) -> tuple[str, str, str, str]:
    """Everything sysid `sysid` may put (what the ACL grants): its own_keys and its state in
    any cell, ``shiner/<swarm>/cell/*/*/state/<sysid>``."""
    return (*own_keys(swarm, sysid), f"{KEY_PREFIX}/{validate_swarm(swarm)}/{CELL}/*/*/{STATE}/{validate_sysid(sysid)}")


def validate_cell(i: int, j: int) -> tuple[int, int]:
    """Return (i, j) if both are ints within +-MAX_CELL_INDEX, else raise ValueError naming them."""
    for name, value in (("i", i), ("j", j)):
        if isinstance(value, bool) or not isinstance(value, int) or abs(value) > MAX_CELL_INDEX:
            raise ValueError(f"invalid cell index {name}={value!r}: must be an integer within +-{MAX_CELL_INDEX}")
    return i, j


def cell_state_key(swarm: str, i: int, j: int, sysid: int) -> str:
    """``shiner/<swarm>/cell/<i>/<j>/state/<sysid>``: where a drone in cell (i, j) publishes its state."""
    validate_cell(i, j)
    return f"{KEY_PREFIX}/{validate_swarm(swarm)}/{CELL}/{i}/{j}/{STATE}/{validate_sysid(sysid)}"


def cell_wildcard(swarm: str, i: int, j: int) -> str:
    """``shiner/<swarm>/cell/<i>/<j>/state/*``: every state published in cell (i, j)."""
    validate_cell(i, j)
    return f"{KEY_PREFIX}/{validate_swarm(swarm)}/{CELL}/{i}/{j}/{STATE}/*"


def all_cells_wildcard(swarm: str) -> str:
    """``shiner/<swarm>/cell/*/*/state/*``: every state of every cell (ground stations, monitors)."""
    return f"{KEY_PREFIX}/{validate_swarm(swarm)}/{CELL}/*/*/{STATE}/*"


def all_state_wildcards(swarm: str) -> tuple[str, str]:
    """Every state of both schemes: ``state/*`` and ``cell/*/*/state/*`` (they never overlap)."""
    return state_wildcard(swarm), all_cells_wildcard(swarm)


def parse_key(key: str, swarm: str | None = None) -> BusKey:
    """Parse a key of any known scheme; WireError(reason ``bad_key``) for anything else.

    With `swarm` given, the key must also belong to that swarm. Valid keys are cached (a
    receiver sees the same few keys again and again; the cache is bounded, so keys made up
    by an attacker cost a parse each and evict nothing that matters for long).
    """
    parsed = _parse_cached(key) if isinstance(key, str) and len(key) <= _CACHED_KEY_LEN else None
    if parsed is None:
        parsed = _parse(key)  # raises the WireError naming what is wrong
    if swarm is not None and parsed.swarm != swarm:
        raise WireError("bad_key", f"key {key!r} is not of swarm {swarm!r}")
    return parsed


_CACHED_KEY_LEN = 128
"""Longer than any valid key (at most ~105 characters): longer ones are never cached."""


@lru_cache(maxsize=4096)
def _parse_cached(key: str) -> BusKey | None:
    try:
        return _parse(key)
    except WireError:
        return None


def _parse(key: str) -> BusKey:
    parts = key.split("/") if isinstance(key, str) else []
    if len(parts) not in (4, 7) or parts[0] != KEY_PREFIX or not parts[1]:
        raise WireError("bad_key", f"not a shiner key: {key!r}")
    if len(parts) == 7:
        return _parse_cell_key(key, parts)
    channel, last = parts[2], parts[3]
    if channel in PER_VEHICLE:
        if _SYSID_TEXT.fullmatch(last) is None or int(last) > MAX_SYSID:
            raise WireError("bad_key", f"bad sysid {last!r} in {key!r}")
        return BusKey(parts[1], channel, sysid=int(last))
    if channel == CMD:
        if last not in COMMAND_KINDS:
            raise WireError("bad_key", f"unknown command kind {last!r} in {key!r}")
        return BusKey(parts[1], channel, kind=last)
    raise WireError("bad_key", f"unknown channel {channel!r} in {key!r}")


def _parse_cell_key(key: str, parts: list[str]) -> BusKey:
    _, swarm, cell, i, j, channel, last = parts
    if cell != CELL or channel != STATE:
        raise WireError("bad_key", f"not a cell state key: {key!r}")
    for text in (i, j):
        if _CELL_TEXT.fullmatch(text) is None or abs(int(text)) > MAX_CELL_INDEX:
            raise WireError("bad_key", f"bad cell index {text!r} in {key!r}")
    if _SYSID_TEXT.fullmatch(last) is None or int(last) > MAX_SYSID:
        raise WireError("bad_key", f"bad sysid {last!r} in {key!r}")
    return BusKey(swarm, STATE, sysid=int(last), cell=(int(i), int(j)))


def key_matches(expr: str, key: str) -> bool:
    """Whether Zenoh key expression `expr` (chunks, ``*`` one chunk, ``**`` any number of
    chunks) matches the concrete `key`. Used by the in-memory bus to behave like Zenoh."""
    return _match(expr.split("/"), key.split("/"))


def _match(pattern: list[str], chunks: list[str]) -> bool:
    if not pattern:
        return not chunks
    head, rest = pattern[0], pattern[1:]
    if head == "**":
        return any(_match(rest, chunks[i:]) for i in range(len(chunks) + 1))
    if not chunks:
        return False
    if head == "*" or head == chunks[0]:
        return _match(rest, chunks[1:])
    return False
