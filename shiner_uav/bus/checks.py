"""Field-by-field checks shared by every wire decoder. Each failure is a WireError naming the field.

Floats must be finite, normal (a subnormal such as 5e-324 is no physical reading: it is a
forged or corrupted value) and inside a closed physical range; ints are real ints (never
bools) inside a range; text is printable ASCII of bounded length, so nothing received can
inject control sequences into an operator's terminal or a log. Pure: no I/O.
"""

from __future__ import annotations

import math
import re
import sys
from typing import Sequence

import msgspec

from shiner_uav.bus.errors import WireError

_MIN_NORMAL = sys.float_info.min  # 2.2250738585072014e-308
_PRINTABLE = re.compile(r"[\x20-\x7e]*")

_raw_decoder = msgspec.msgpack.Decoder()


def check_float(name: str, value: float, lo: float, hi: float) -> float:
    """`value` if finite, zero or normal, and within [lo, hi]; WireError otherwise."""
    if not math.isfinite(value):
        raise WireError("non_finite", f"{name} is {value}")
    if value != 0.0 and abs(value) < _MIN_NORMAL:
        raise WireError("implausible", f"{name} is subnormal ({value!r})")
    if not lo <= value <= hi:
        raise WireError("implausible", f"{name} {value!r} outside [{lo}, {hi}]")
    return value


def check_optional_float(name: str, value: float | None, lo: float, hi: float) -> float | None:
    """None, or a float passing `check_float`."""
    return None if value is None else check_float(name, value, lo, hi)


def check_int(name: str, value: int, lo: int, hi: int) -> int:
    """`value` if an int (not a bool) within [lo, hi]; WireError otherwise."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise WireError("malformed", f"{name} is not an integer")
    if not lo <= value <= hi:
        raise WireError("implausible", f"{name} {value} outside [{lo}, {hi}]")
    return value


def check_text(name: str, value: str, max_len: int, pattern: re.Pattern[str] | None = None) -> str:
    """`value` if printable ASCII, at most `max_len` characters, and matching `pattern`."""
    if len(value) > max_len:
        raise WireError("implausible", f"{name} longer than {max_len} characters")
    if _PRINTABLE.fullmatch(value) is None:
        raise WireError("implausible", f"{name} has non-printable or non-ASCII characters")
    if pattern is not None and pattern.fullmatch(value) is None:
        raise WireError("implausible", f"{name} {value!r} does not match {pattern.pattern}")
    return value


def check_size(payload: bytes, max_bytes: int) -> None:
    """Oversized payloads are rejected before any decoding."""
    if len(payload) > max_bytes:
        raise WireError("oversized", f"{len(payload)} bytes > {max_bytes}")


def classify_undecodable(payload: bytes, exc: Exception, version: int, length: int) -> WireError:
    """Why a typed decode failed: ``version`` (another version's array), ``malformed``
    otherwise; an array of the right version but the wrong length says so in the detail."""
    try:
        raw = _raw_decoder.decode(payload)
    except msgspec.DecodeError:
        return WireError("malformed", str(exc))
    if isinstance(raw, list) and raw and isinstance(raw[0], int) and not isinstance(raw[0], bool):
        if raw[0] != version:
            return WireError("version", f"version {raw[0]}, expected {version}")
        if len(raw) != length:
            return WireError("malformed", f"array of {len(raw)} fields, expected {length}")
    return WireError("malformed", str(exc))


def decode_exact(
    decoder: msgspec.msgpack.Decoder, payload: bytes, version: int, fields: Sequence[str]
) -> object:
    """Decode `payload` with a typed array decoder, requiring exactly len(`fields`) elements.

    msgspec fills missing trailing fields that have defaults; the wire format has no optional
    positions, so a short (or long) array is ``malformed`` and another version ``version``.
    """
    length = len(fields)
    try:
        msg = decoder.decode(payload)
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        raise classify_undecodable(payload, exc, version, length) from None
    # the array header says how many elements were sent: fixarray 0x90-0x9f, array16 0xdc
    head = payload[0]
    count = head - 0x90 if 0x90 <= head <= 0x9F else (int.from_bytes(payload[1:3], "big") if head == 0xDC else -1)
    if count != length:
        raise classify_undecodable(payload, ValueError("wrong array length"), version, length)
    if msg.version != version:  # type: ignore[attr-defined]
        raise WireError("version", f"version {msg.version}, expected {version}")  # type: ignore[attr-defined]
    return msg
