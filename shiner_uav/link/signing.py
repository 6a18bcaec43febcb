"""MAVLink 2 signing for the pymavlink backend: the key file, and the codec's signing state."""

from __future__ import annotations

import hashlib
import time
from pathlib import Path
from typing import Any

from shiner_uav.link.base import LinkError

SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01 00:00 UTC: signing timestamps count 10 us units from here


def load_signing_key(path: str | Path) -> bytes:
    """A 32-byte MAVLink 2 signing key from a file: 64 hex digits, 32 raw bytes, or a passphrase (SHA-256)."""
    data = Path(path).read_bytes()
    text = data.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(data) == 32:
        return data
    if not text:
        raise LinkError(f"signing key file {path} is empty")
    return hashlib.sha256(text).digest()


def start_signing(mav: Any, key: bytes, link_id: int, allow_unsigned: bool) -> None:
    """Sign every packet `mav` (a pymavlink MAVLink codec) sends with `key` (32 bytes) on link_id,
    the timestamp starting from the wall clock; allow_unsigned also accepts unsigned packets in."""
    if len(key) != 32:
        raise LinkError(f"signing key must be 32 bytes, got {len(key)}")
    mav.signing.secret_key = bytes(key)
    mav.signing.sign_outgoing = True
    mav.signing.link_id = link_id
    mav.signing.timestamp = int((max(time.time(), SIGNING_EPOCH_UNIX_S) - SIGNING_EPOCH_UNIX_S) * 100_000)
    if allow_unsigned:
        mav.signing.allow_unsigned_callback = lambda _mav, _msg_id: True
