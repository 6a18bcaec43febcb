"""The signed envelope around every message on the bus (ENVELOPE_VERSION 1).

Layout (73 bytes on top of the message): ``tag (1 byte, 0xE1) | stamp (8 bytes, big-endian
unsigned, microseconds of the sender's signing clock) | body (the wire message) |
signature (64 bytes, Ed25519)``. The signature covers ``DOMAIN | key | 0x00 | tag | stamp |
body``: the key expression binds the message to its swarm, channel and sender, so a state
cannot be replayed as another drone's, on another swarm, or as a status. The tag is not a
msgpack array header, so an unsigned message (which always starts with one) is told apart
from a damaged envelope: receivers count ``unsigned`` and ``malformed`` separately.

The stamp is the anti-replay counter and the sender's clock in one: strictly increasing per
sender (`shiner_uav.bus.security.Signer`), it is what receivers compare with that sender's
earlier stamps, before spending a signature check. Pure byte handling: no keys, no I/O.
"""

from __future__ import annotations

ENVELOPE_VERSION = 1
TAG = 0xE1
DOMAIN = b"shiner-uav/envelope/1\x00"
STAMP_BYTES = 8
SIGNATURE_BYTES = 64
OVERHEAD_BYTES = 1 + STAMP_BYTES + SIGNATURE_BYTES
MAX_ENVELOPE_BYTES = 2048
"""The largest signed payload any receiver looks at (the largest message, a command with
255 targets, is ~1.5 kB); transports truncate beyond this so the size check still fires."""

MAX_STAMP_US = 2**63 - 1


def looks_unsigned(payload: bytes) -> bool:
    """Whether `payload` starts like a bare msgpack array (a message without an envelope)."""
    return bool(payload) and (0x90 <= payload[0] <= 0x9F or payload[0] in (0xDC, 0xDD))


def signed_bytes(key: str, head_and_body: bytes) -> bytes:
    """What the signature covers: DOMAIN, the key, a separator, then tag, stamp and body."""
    return DOMAIN + key.encode() + b"\x00" + head_and_body


def head(stamp_us: int) -> bytes:
    """The tag and the stamp, ready to be followed by the body."""
    return bytes((TAG,)) + stamp_us.to_bytes(STAMP_BYTES, "big")


def split(payload: bytes) -> tuple[int, bytes, bytes, bytes] | None:
    """(stamp_us, head_and_body, body, signature) of a well-formed envelope, else None."""
    if len(payload) < OVERHEAD_BYTES + 1 or payload[0] != TAG:
        return None
    stamp = int.from_bytes(payload[1 : 1 + STAMP_BYTES], "big")
    if stamp > MAX_STAMP_US:
        return None
    head_and_body = payload[:-SIGNATURE_BYTES]
    return stamp, head_and_body, head_and_body[1 + STAMP_BYTES :], payload[-SIGNATURE_BYTES:]
