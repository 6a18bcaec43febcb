"""Encoding that never raises: every outgoing field is clamped to its MAVLink type.

`pack(msg, mav)` packs a pymavlink message with a link's MAVLink object. The fast path
is pymavlink's own pack; if that fails (struct.error for an int16 velocity of 50000
cm/s, OverflowError for a float32 of 3e38 * 10, a NaN in an integer field, a string
that is too long) every field is clamped to its MAVLink type and the pack is retried.
Only if that fails too is an EncodeError raised, which the transport counts and logs.
"""

from __future__ import annotations

import math
from typing import Any

FLT_MAX = 3.4028234663852886e38
INT_RANGES = {
    "int8_t": (-(1 << 7), (1 << 7) - 1), "uint8_t": (0, (1 << 8) - 1),
    "int16_t": (-(1 << 15), (1 << 15) - 1), "uint16_t": (0, (1 << 16) - 1),
    "int32_t": (-(1 << 31), (1 << 31) - 1), "uint32_t": (0, (1 << 32) - 1),
    "int64_t": (-(1 << 63), (1 << 63) - 1), "uint64_t": (0, (1 << 64) - 1),
    "uint8_t_mavlink_version": (0, 255),
}


class EncodeError(Exception):
    """A message that could not be packed even after clamping."""


def clamp_value(ftype: str, value: Any) -> Any:
    """One scalar clamped to a MAVLink field type (NaN kept for floats, 0 for integers)."""
    if ftype in ("float", "double"):
        try:
            x = float(value)
        except (TypeError, ValueError):
            return math.nan
        if ftype == "float" and math.isfinite(x) and abs(x) > FLT_MAX:
            return math.copysign(FLT_MAX, x)
        if ftype == "float" and math.isinf(x):
            return x  # infinity packs as a float32 infinity
        return x
    low, high = INT_RANGES.get(ftype, INT_RANGES["int64_t"])
    try:
        x = float(value)
    except (TypeError, ValueError):
        return 0
    if math.isnan(x):
        return 0
    if x <= low:
        return low
    if x >= high:
        return high
    return int(x) if not isinstance(value, int) else value


def fields(msg_or_class: Any) -> list[tuple[str, str, int]]:
    """(name, MAVLink type, array length or 0) of each field.

    pymavlink lists fieldtypes in declaration order but array_lengths in wire order.
    """
    lengths = dict(zip(msg_or_class.ordered_fieldnames, msg_or_class.array_lengths))
    return [(name, ftype, lengths[name]) for name, ftype in zip(msg_or_class.fieldnames, msg_or_class.fieldtypes)]


def clamp_fields(msg: Any) -> int:
    """Clamp every field of msg in place to its type (and arrays to their length); returns fields changed."""
    changed = 0
    for name, ftype, length in fields(msg):
        value = getattr(msg, name)
        if ftype == "char":
            raw = value.encode("utf-8", "replace") if isinstance(value, str) else bytes(value or b"")
            new: Any = raw[: length or 1]
        elif length:
            items = list(value) if isinstance(value, (list, tuple, bytes, bytearray)) else [value]
            items = (items + [0] * length)[:length]
            new = [clamp_value(ftype, v) for v in items]
        else:
            new = clamp_value(ftype, value)
        if new != value and not (isinstance(new, float) and isinstance(value, float) and math.isnan(new) and math.isnan(value)):
            setattr(msg, name, new)
            changed += 1
    return changed


def pack(msg: Any, mav: Any) -> tuple[bytes, int]:
    """(bytes, fields clamped) for msg packed with mav; EncodeError if it cannot be packed."""
    try:
        return msg.pack(mav), 0
    except Exception:  # struct.error, OverflowError, TypeError, ValueError from odd field values
        pass
    changed = clamp_fields(msg)
    try:
        return msg.pack(mav), max(1, changed)
    except Exception as exc:
        raise EncodeError(f"{msg.get_type()}: {exc!r}") from None
