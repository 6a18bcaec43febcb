"""The key scheme of the swarm bus: the one place Zenoh key expressions are built and parsed.

Scheme 1 (KEY_SCHEME = 1), every key under ``shiner/<swarm>/``:

=====================================  ==========================================  =========
key                                    what is put there                           signed by
=====================================  ==========================================  =========
``shiner/<swarm>/state/<sysid>``       StateMessage, 5 Hz, neighbours use it       sysid
``shiner/<swarm>/status/<sysid>``      StatusMessage, 1 Hz, for ``swarm status``   sysid
``shiner/<swarm>/cmd/<kind>``          SwarmCommand (go, hold, resume, land, rtl)  operator
``shiner/<swarm>/ack/<sysid>``         CommandAck, one per command and vehicle     sysid
=====================================  ==========================================  =========

`<sysid>` is canonical decimal 1..255 (no leading zero), `<kind>` one of COMMAND_KINDS.
Everything else, in particular the spatial scheme that comes later
(``shiner/<swarm>/cell/<i>/<j>/state/<sysid>``), is added here: `parse_key` returns the
same `BusKey` (channel + sysid or kind) for every scheme, so consumers never split keys
themselves. The transport ACL (shiner_uav.keys.zenoh_profiles) and the signature layer
(shiner_uav.bus.security) both take their keys from this module.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from shiner_uav.bus.errors import WireError

KEY_SCHEME = 1
"""Bumped when the layout of keys changes; `parse_key` knows every scheme it accepts."""

KEY_PREFIX = "shiner"
MIN_SYSID = 1
MAX_SYSID = 255
"""MAVLink system ids: 1..255 (0 is broadcast and never a vehicle)."""

STATE = "state"
STATUS = "status"
CMD = "cmd"
ACK = "ack"
CHANNELS = (STATE, STATUS, CMD, ACK)
PER_VEHICLE = (STATE, STATUS, ACK)
"""Channels whose last chunk is the sender's sysid (signed with that sysid's key)."""

COMMAND_KINDS = ("go", "hold", "resume", "land", "rtl")

_FORBIDDEN_SWARM_CHARS = set("/*$#?")
_SYSID_TEXT = re.compile(r"[1-9][0-9]{0,2}")
MAX_SWARM_LEN = 64


@dataclass(frozen=True)
class BusKey:
    """A parsed key: the swarm, the channel, and the sysid (per-vehicle channels) or the
    command kind (``cmd``)."""

    swarm: str
    channel: str
    sysid: int | None = None
    kind: str | None = None

    @property
    def sender(self) -> int | str:
        """Who must have signed a message on this key: a sysid, or "operator" for commands."""
        return "operator" if self.channel == CMD else self.sysid  # type: ignore[return-value]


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
    """The keys sysid `sysid` may put: its state, status and ack keys (the ACL grants these)."""
    return state_key(swarm, sysid), status_key(swarm, sysid), ack_key(swarm, sysid)


def parse_key(key: str, swarm: str | None = None) -> BusKey:
    """Parse a key of any known scheme; WireError(reason ``bad_key``) for anything else.

    With `swarm` given, the key must also belong to that swarm.
    """
    parts = key.split("/") if isinstance(key, str) else []
    if len(parts) != 4 or parts[0] != KEY_PREFIX or not parts[1]:
        raise WireError("bad_key", f"not a shiner key: {key!r}")
    if swarm is not None and parts[1] != swarm:
        raise WireError("bad_key", f"key {key!r} is not of swarm {swarm!r}")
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
