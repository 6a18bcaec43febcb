"""The neighbour-exchange wire format: one compact, versioned state message per drone.

The family: this module (StateMessage, the shared FlightState and WireLimits) and
`shiner_uav.bus.messages` (StatusMessage, SwarmCommand, CommandAck); every message is a
msgpack array whose first element is WIRE_VERSION. Signed payloads wrap these bytes in
the envelope of `shiner_uav.bus.envelope`; this module only sees the inner bytes.

A state message (WIRE_VERSION 2), about 85 bytes unsigned and 160 signed:
``[version, sysid, seq, sent_time_s, north_m, east_m, down_m, vn_mps, ve_mps, vd_mps,
sensor, flight_state, frame_id]``. Positions are in the shared swarm frame (NED, metres,
around the swarm reference point), velocities NED in m/s, ``sent_time_s`` is unix time
at the sender (a plausibility check only: staleness is judged on receive times),
``frame_id`` names the swarm frame (`frame_id_of` the reference point; 0 = not declared),
so that a drone flying in another frame (another reference point) is never mixed in.
Version 2 added ``frame_id`` and the field-by-field checks below (version 1 let ``sensor``
= 1e308, subnormal positions and an extra trailing element through).

Decoding validates every field and raises `WireError` with a machine-readable `reason`.
Pure: no I/O, no zenoh, no asyncio. Keys: `shiner_uav.bus.keyexpr` (re-exported here).
"""

from __future__ import annotations

import enum
import math
import sys
import struct
import zlib

import msgspec

from shiner_uav.bus.checks import check_float, check_int, check_optional_float, check_size, decode_exact
from shiner_uav.bus.errors import WireError
from shiner_uav.bus.keyexpr import (  # noqa: F401  (re-exported: the historical import path)
    KEY_PREFIX,
    MAX_SYSID,
    MIN_SYSID,
    parse_key,
    state_key,
    state_wildcard,
    validate_swarm,
)

WIRE_VERSION = 2
"""Bumped whenever a field layout or meaning changes; decoders reject other versions."""

MAX_PAYLOAD_BYTES = 256
"""Unsigned state payloads longer than this are rejected before decoding (~85 bytes)."""

MAX_SEQ = 2**63 - 1
MIN_UNIX_S = 0.0
MAX_UNIX_S = 2.0**32
"""A unix time stamp is physical between 1970 and 2106; a companion without a real-time
clock may well send 1970, which is why the relative check is per sender (neighbours.py)."""

REASONS = ("malformed", "oversized", "version", "non_finite", "implausible", "sysid_mismatch")
"""Every `WireError.reason` that `decode_state` can raise; `sysid_from_key` adds ``bad_key``."""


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


class StateMessage(msgspec.Struct, array_like=True, frozen=True, forbid_unknown_fields=True):
    """One drone's published state. Fields in wire order; see the module docstring for frames.

    `sensor` is the raw sensor value (or the brightness, as the agent chooses), None if not
    yet read. `seq` counts up by one per publication from 0 at agent start. `frame_id`:
    `frame_id_of` the swarm reference point, 0 if the sender does not declare it.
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
    frame_id: int = 0


STATE_FIELDS = StateMessage.__struct_fields__


class WireLimits(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Physical limits applied on decode (metres, m/s, seconds, sensor units).

    `max_range_m`: largest horizontal distance from the swarm reference point (and largest
    |north_m|, |east_m|); `max_abs_down_m`: largest |down_m|; `max_speed_mps`: largest 3-D
    speed (and per component); `max_abs_sensor`: largest |sensor| (a lux meter in sunlight
    reads ~1e5). `max_future_s` / `max_past_s`: optional absolute bounds on `sent_time_s`
    against the receiver's unix clock; None (the default) leaves the time check to the
    neighbour table's per-sender offset estimate, so a companion whose clock is off still
    hears its neighbours.
    """

    max_range_m: float = 10_000.0
    max_abs_down_m: float = 2_000.0
    max_speed_mps: float = 50.0
    max_abs_sensor: float = 1e6
    max_future_s: float | None = None
    max_past_s: float | None = None

    def __post_init__(self) -> None:
        for name in ("max_range_m", "max_abs_down_m", "max_speed_mps", "max_abs_sensor",
                     "max_future_s", "max_past_s"):
            value = getattr(self, name)
            if value is None and name in ("max_future_s", "max_past_s"):
                continue
            if not math.isfinite(value) or value <= 0:
                raise ValueError(f"`{name}` must be finite and > 0, got {value}")


DEFAULT_LIMITS = WireLimits()

_MIN_NORMAL = sys.float_info.min
_encoder = msgspec.msgpack.Encoder()
_decoder = msgspec.msgpack.Decoder(StateMessage)


def encode_state(msg: StateMessage) -> bytes:
    """The msgpack bytes of `msg` (no validation; the receiver validates)."""
    return _encoder.encode(msg)


def decode_state(
    payload: bytes,
    key_sysid: int,
    now_unix_s: float | None = None,
    limits: WireLimits = DEFAULT_LIMITS,
) -> StateMessage:
    """Decode and validate one unsigned state payload received on the key of `key_sysid`.

    Raises WireError with reason oversized (longer than MAX_PAYLOAD_BYTES), malformed (not a
    state message: wrong types, wrong array length), version (another WIRE_VERSION),
    non_finite (NaN/inf anywhere), implausible (any field outside its physical range, a
    subnormal float, a send time outside `limits`' optional window around `now_unix_s`),
    sysid_mismatch (message sysid differs from the key's).
    """
    check_size(payload, MAX_PAYLOAD_BYTES)
    msg: StateMessage = decode_exact(_decoder, payload, WIRE_VERSION, STATE_FIELDS)  # type: ignore[assignment]
    validate_state(msg, limits)
    if msg.sysid != key_sysid:
        raise WireError("sysid_mismatch", f"message sysid {msg.sysid} on key sysid {key_sysid}")
    if now_unix_s is not None:
        lead_s = msg.sent_time_s - now_unix_s
        if limits.max_future_s is not None and lead_s > limits.max_future_s:
            raise WireError("implausible", f"sent {lead_s:.1f} s in the future")
        if limits.max_past_s is not None and -lead_s > limits.max_past_s:
            raise WireError("implausible", f"sent {-lead_s:.1f} s in the past")
    return msg


def _state_in_range(msg: StateMessage, limits: WireLimits) -> bool:
    """Whether every check of `validate_state` passes, in one expression (the common case,
    ~3x cheaper); False sends the message through the checks that name what is wrong."""
    r, d, v, mn = limits.max_range_m, limits.max_abs_down_m, limits.max_speed_mps, _MIN_NORMAL
    n, e, dn, vn, ve, vd, t, sensor = (msg.north_m, msg.east_m, msg.down_m, msg.vn_mps, msg.ve_mps, msg.vd_mps,
                                       msg.sent_time_s, msg.sensor)
    return (type(msg.sysid) is int and MIN_SYSID <= msg.sysid <= MAX_SYSID
            and type(msg.seq) is int and 0 <= msg.seq <= MAX_SEQ
            and type(msg.frame_id) is int and 0 <= msg.frame_id <= 2**32 - 1
            and MIN_UNIX_S <= t <= MAX_UNIX_S and abs(t) >= mn
            and -r <= n <= r and (n == 0.0 or abs(n) >= mn) and -r <= e <= r and (e == 0.0 or abs(e) >= mn)
            and -d <= dn <= d and (dn == 0.0 or abs(dn) >= mn)
            and -v <= vn <= v and (vn == 0.0 or abs(vn) >= mn) and -v <= ve <= v and (ve == 0.0 or abs(ve) >= mn)
            and -v <= vd <= v and (vd == 0.0 or abs(vd) >= mn)
            and (sensor is None or (-limits.max_abs_sensor <= sensor <= limits.max_abs_sensor
                                    and (sensor == 0.0 or abs(sensor) >= mn)))
            and math.hypot(n, e) <= r and math.hypot(vn, ve, vd) <= v)


def validate_state(msg: StateMessage, limits: WireLimits = DEFAULT_LIMITS) -> None:
    """Every field of `msg` against its physical range (WireError on the first failure)."""
    if not _state_in_range(msg, limits):
        _check_state_fields(msg, limits)


def _check_state_fields(msg: StateMessage, limits: WireLimits) -> None:
    """The field-by-field checks of `validate_state`, each naming what is wrong."""
    r, d, v = limits.max_range_m, limits.max_abs_down_m, limits.max_speed_mps
    # non-finite first, so NaN anywhere is reported as such rather than as out of range
    for name in ("sent_time_s", "north_m", "east_m", "down_m", "vn_mps", "ve_mps", "vd_mps"):
        if not math.isfinite(getattr(msg, name)):
            raise WireError("non_finite", f"{name} is {getattr(msg, name)}")
    if msg.sensor is not None and not math.isfinite(msg.sensor):
        raise WireError("non_finite", f"sensor is {msg.sensor}")
    check_int("sysid", msg.sysid, MIN_SYSID, MAX_SYSID)
    check_int("seq", msg.seq, 0, MAX_SEQ)
    check_float("sent_time_s", msg.sent_time_s, MIN_UNIX_S, MAX_UNIX_S)
    check_float("north_m", msg.north_m, -r, r)
    check_float("east_m", msg.east_m, -r, r)
    check_float("down_m", msg.down_m, -d, d)
    check_float("vn_mps", msg.vn_mps, -v, v)
    check_float("ve_mps", msg.ve_mps, -v, v)
    check_float("vd_mps", msg.vd_mps, -v, v)
    check_optional_float("sensor", msg.sensor, -limits.max_abs_sensor, limits.max_abs_sensor)
    check_int("frame_id", msg.frame_id, 0, 2**32 - 1)
    if math.hypot(msg.north_m, msg.east_m) > r:
        raise WireError("implausible", f"position beyond {r} m")
    speed = math.hypot(msg.vn_mps, msg.ve_mps, msg.vd_mps)
    if speed > v:
        raise WireError("implausible", f"speed {speed:.1f} m/s > {v}")


def frame_id_of(lat_deg: float, lon_deg: float, alt_amsl_m: float) -> int:
    """A 32-bit id of a swarm reference point (CRC-32 of it rounded to 1e-7 deg and 1 cm);
    never 0, so 0 can mean "not declared". Drones agree on it iff they share the frame."""
    packed = struct.pack(">qqq", round(lat_deg * 1e7), round(lon_deg * 1e7), round(alt_amsl_m * 100))
    return zlib.crc32(packed) or 1


def sysid_from_key(key: str, swarm: str | None = None) -> int:
    """The sysid in a state key (canonical decimal 1..255); WireError('bad_key') otherwise.

    With `swarm` given, the key must also belong to that swarm.
    """
    parsed = parse_key(key, swarm)
    if parsed.channel != "state":
        raise WireError("bad_key", f"not a state key: {key!r}")
    assert parsed.sysid is not None
    return parsed.sysid


__all__ = [
    "WIRE_VERSION", "MAX_PAYLOAD_BYTES", "REASONS", "FlightState", "StateMessage", "WireError",
    "WireLimits", "DEFAULT_LIMITS", "encode_state", "decode_state", "validate_state", "frame_id_of",
    "state_key", "state_wildcard", "sysid_from_key", "validate_swarm", "MIN_SYSID", "MAX_SYSID",
    "KEY_PREFIX",
]
