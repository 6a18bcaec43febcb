"""The neighbour-exchange wire format: one compact, versioned state message per drone.

A state message is a msgpack array (msgspec ``array_like`` Struct), about 90 bytes:
``[version, sysid, seq, sent_time_s, north_m, east_m, down_m, vn_mps, ve_mps, vd_mps,
sensor, flight_state]``. Positions are in the shared swarm frame (NED, metres, around the
swarm reference point), velocities NED in m/s, ``sent_time_s`` is unix time in seconds.

Decoding validates everything a hostile or broken peer could send and raises
`WireError` with a short machine-readable `reason`. Pure: no I/O, no zenoh, no asyncio.
Key expressions: ``shiner/<swarm>/state/<sysid>``.
"""

from __future__ import annotations

import enum
import math
import re

import msgspec

WIRE_VERSION = 1
"""Bumped whenever the field layout or meaning changes; decoders reject other versions."""

MAX_PAYLOAD_BYTES = 256
"""Payloads longer than this are rejected before decoding (a state message is ~90 bytes)."""

MIN_SYSID = 1
MAX_SYSID = 255
"""MAVLink system ids: 1..255 (0 is broadcast and never a vehicle)."""

KEY_PREFIX = "shiner"

REASONS = ("malformed", "oversized", "version", "non_finite", "implausible", "sysid_mismatch")
"""Every `WireError.reason` that `decode_state` can raise; `sysid_from_key` adds ``bad_key``."""


class WireError(ValueError):
    """A payload or key expression was rejected; `reason` is one of REASONS or ``bad_key``."""

    def __init__(self, reason: str, detail: str = "") -> None:
        self.reason = reason
        self.detail = detail
        super().__init__(f"{reason}: {detail}" if detail else reason)


class FlightState(enum.IntEnum):
    """What the publishing agent is doing; sent as a small int."""

    GROUND = 0
    TAKEOFF = 1
    READY = 2  # at its altitude layer, ready to swarm (what --wait-swarm counts)
    SWARMING = 3
    HOLD = 4
    LANDING = 5
    RTL = 6
    LANDED = 7
    FAILSAFE = 8


class StateMessage(msgspec.Struct, array_like=True, frozen=True):
    """One drone's published state. Fields in wire order; see the module docstring for frames.

    `sensor` is the raw sensor value (or the brightness, as the agent chooses), None if not
    yet read. `seq` counts up by one per publication from 0 at agent start.
    """

    version: int
    sysid: int
    seq: int
    sent_time_s: float
    north_m: float
    east_m: float
    down_m: float
    vn_mps: float
    ve_mps: float
    vd_mps: float
    sensor: float | None
    flight_state: FlightState


class WireLimits(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Plausibility limits applied on decode (metres, m/s, seconds).

    `max_range_m`: largest horizontal distance from the swarm reference point;
    `max_abs_down_m`: largest |down_m|; `max_speed_mps`: largest 3-D speed;
    `max_future_s` / `max_past_s`: how far `sent_time_s` may lead / lag the receiver's unix
    clock (drones' clocks are GPS/NTP-synchronised; the table's staleness uses local receive
    time, not this).
    """

    max_range_m: float = 10_000.0
    max_abs_down_m: float = 2_000.0
    max_speed_mps: float = 50.0
    max_future_s: float = 2.0
    max_past_s: float = 30.0

    def __post_init__(self) -> None:
        for name in ("max_range_m", "max_abs_down_m", "max_speed_mps", "max_future_s", "max_past_s"):
            value = getattr(self, name)
            if not math.isfinite(value) or value <= 0:
                raise ValueError(f"`{name}` must be finite and > 0, got {value}")


DEFAULT_LIMITS = WireLimits()

_encoder = msgspec.msgpack.Encoder()
_decoder = msgspec.msgpack.Decoder(StateMessage)
_raw_decoder = msgspec.msgpack.Decoder()


def encode_state(msg: StateMessage) -> bytes:
    """The msgpack bytes of `msg` (no validation; the receiver validates)."""
    return _encoder.encode(msg)


def decode_state(
    payload: bytes,
    key_sysid: int,
    now_unix_s: float,
    limits: WireLimits = DEFAULT_LIMITS,
) -> StateMessage:
    """Decode and validate one payload received on the key of `key_sysid`.

    Raises WireError with reason oversized (longer than MAX_PAYLOAD_BYTES), malformed (not a
    state message), version (another WIRE_VERSION), non_finite (NaN/inf anywhere),
    implausible (sysid/seq out of range, position/speed beyond `limits`, send time too far
    from `now_unix_s`), sysid_mismatch (message sysid differs from the key's).
    """
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise WireError("oversized", f"{len(payload)} bytes > {MAX_PAYLOAD_BYTES}")
    try:
        msg = _decoder.decode(payload)
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        raise _classify_undecodable(payload, exc) from None
    if msg.version != WIRE_VERSION:
        raise WireError("version", f"version {msg.version}, expected {WIRE_VERSION}")
    floats = (
        msg.sent_time_s, msg.north_m, msg.east_m, msg.down_m,
        msg.vn_mps, msg.ve_mps, msg.vd_mps,
        0.0 if msg.sensor is None else msg.sensor,
    )
    if not all(map(math.isfinite, floats)):
        raise WireError("non_finite", "NaN or infinite field")
    if not MIN_SYSID <= msg.sysid <= MAX_SYSID:
        raise WireError("implausible", f"sysid {msg.sysid} outside {MIN_SYSID}..{MAX_SYSID}")
    if msg.sysid != key_sysid:
        raise WireError("sysid_mismatch", f"message sysid {msg.sysid} on key sysid {key_sysid}")
    if not 0 <= msg.seq < 2**63:
        raise WireError("implausible", f"seq {msg.seq}")
    if math.hypot(msg.north_m, msg.east_m) > limits.max_range_m:
        raise WireError("implausible", f"position beyond {limits.max_range_m} m")
    if abs(msg.down_m) > limits.max_abs_down_m:
        raise WireError("implausible", f"down_m beyond {limits.max_abs_down_m} m")
    speed = math.hypot(msg.vn_mps, msg.ve_mps, msg.vd_mps)  # no overflow for huge values
    if speed > limits.max_speed_mps:
        raise WireError("implausible", f"speed {speed:.1f} m/s > {limits.max_speed_mps}")
    lead_s = msg.sent_time_s - now_unix_s
    if lead_s > limits.max_future_s:
        raise WireError("implausible", f"sent {lead_s:.1f} s in the future")
    if -lead_s > limits.max_past_s:
        raise WireError("implausible", f"sent {-lead_s:.1f} s in the past")
    return msg


def _classify_undecodable(payload: bytes, exc: Exception) -> WireError:
    """A typed decode failed: `version` if it looks like another version's array, else malformed."""
    try:
        raw = _raw_decoder.decode(payload)
    except msgspec.DecodeError:
        return WireError("malformed", str(exc))
    if (
        isinstance(raw, list) and raw
        and isinstance(raw[0], int) and not isinstance(raw[0], bool)
        and raw[0] != WIRE_VERSION
    ):
        return WireError("version", f"version {raw[0]}, expected {WIRE_VERSION}")
    return WireError("malformed", str(exc))


# --- key expressions -----------------------------------------------------------------

_FORBIDDEN_SWARM_CHARS = set("/*$#?")
_SYSID_TEXT = re.compile(r"[1-9][0-9]{0,2}")


def validate_swarm(swarm: str) -> str:
    """Return `swarm` if usable as one key-expression chunk, else raise ValueError naming it."""
    if not isinstance(swarm, str) or not swarm:
        raise ValueError(f"invalid swarm name {swarm!r}: must be a non-empty string")
    bad = sorted(set(swarm) & _FORBIDDEN_SWARM_CHARS)
    if bad:
        raise ValueError(f"invalid swarm name {swarm!r}: must not contain {' '.join(bad)}")
    if any(ch.isspace() or not ch.isprintable() for ch in swarm):
        raise ValueError(f"invalid swarm name {swarm!r}: must not contain whitespace or control characters")
    return swarm


def _validate_sysid(sysid: int) -> int:
    if isinstance(sysid, bool) or not isinstance(sysid, int) or not MIN_SYSID <= sysid <= MAX_SYSID:
        raise ValueError(f"invalid sysid {sysid!r}: must be an integer {MIN_SYSID}..{MAX_SYSID}")
    return sysid


def state_key(swarm: str, sysid: int) -> str:
    """The key a drone publishes its state on: ``shiner/<swarm>/state/<sysid>``."""
    return f"{KEY_PREFIX}/{validate_swarm(swarm)}/state/{_validate_sysid(sysid)}"


def state_wildcard(swarm: str) -> str:
    """The key expression matching every drone's state in `swarm`: ``shiner/<swarm>/state/*``."""
    return f"{KEY_PREFIX}/{validate_swarm(swarm)}/state/*"


def sysid_from_key(key: str, swarm: str | None = None) -> int:
    """The sysid in a state key (canonical decimal 1..255); WireError('bad_key') otherwise.

    With `swarm` given, the key must also belong to that swarm.
    """
    parts = key.split("/") if isinstance(key, str) else []
    if (
        len(parts) != 4 or parts[0] != KEY_PREFIX or parts[2] != "state"
        or not parts[1] or (swarm is not None and parts[1] != swarm)
        or _SYSID_TEXT.fullmatch(parts[3]) is None
    ):
        raise WireError("bad_key", f"not a state key: {key!r}")
    sysid = int(parts[3])
    if sysid > MAX_SYSID:
        raise WireError("bad_key", f"sysid {sysid} out of range in {key!r}")
    return sysid
