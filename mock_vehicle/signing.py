"""MAVLink 2 signing of one vehicle, with ArduPilot's acceptance rules.

ArduPilot (libraries/GCS_MAVLink/GCS_Signing.cpp) keeps one key and one timestamp for
all its channels (a single mavlink_signing_t and a shared signing_streams table, so a
packet replayed on another link is caught), stores the key from SETUP_SIGNING and
starts sending at the stored timestamp + 60 s; an all-zero key with timestamp 0 turns
signing off. Incoming packets are checked as mavlink_signature_check (mavlink_helpers.h)
does: the signature first, then the timestamp against the stream of (link id, system,
component): a new stream may be at most one minute older than our timestamp, a known
stream must move forward; at most 16 streams. accept_unsigned_callback then lets an
unsigned or badly signed packet through only on channel 0 (USB) or when it is a
RADIO_STATUS / RADIO packet. Rejections are counted by kind.

pymavlink's own check advances a stream's timestamp before it has verified the
signature (a forged packet with a huge timestamp would lock the real sender out), so
the transport parses with pymavlink's check off and calls `check` here instead.
"""

from __future__ import annotations

import hashlib
import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink

SIGNING_EPOCH_UNIX_S = 1420070400  # MAVLink 2 signing timestamps count 10 us units from 2015-01-01
ONE_MINUTE = 60 * 100 * 1000  # in 10 us units
MAX_STREAMS = 16  # MAVLINK_MAX_SIGNING_STREAMS
ACCEPT_UNSIGNED = (109, 166)  # RADIO_STATUS, RADIO (ardupilotmega)
REJECTIONS = ("unsigned", "bad_signature", "replay", "old_timestamp", "no_signing_streams")


def signing_timestamp_now() -> int:
    """MAVLink 2 signing timestamp for now (10 us units since 2015-01-01)."""
    return int((time.time() - SIGNING_EPOCH_UNIX_S) * 100_000)


class SigningPolicy:
    """Key, timestamp and stream table of a vehicle; `check` decides on each received frame."""

    def __init__(self, usb_link: int | None = None) -> None:
        self.key: bytes | None = None
        self.usb_link = usb_link
        self.streams: dict[tuple[int, int, int], int] = {}
        self.counters = {kind: 0 for kind in REJECTIONS}
        self.tx = mavlink.MAVLinkSigning()  # shared by every link's encoder: one key, one timestamp

    @property
    def enabled(self) -> bool:
        return self.key is not None

    @property
    def timestamp(self) -> int:
        """Our signing timestamp (10 us units since 2015): the next one we send."""
        return self.tx.timestamp

    def set_key(self, key: bytes | None, timestamp: int) -> None:
        """Install a key (None turns signing off); outgoing timestamps start at timestamp."""
        self.key = key if key and len(key) == 32 else None
        self.tx.secret_key = self.key
        self.tx.sign_outgoing = self.key is not None
        self.tx.link_id = 0
        self.tx.timestamp = max(0, int(timestamp))
        self.streams.clear()

    def check(self, frame: bytes, msg_id: int, link_id: int) -> str | None:
        """None if the frame is accepted, else the rejection kind (counted)."""
        if self.key is None:
            return None
        reason = self._verify(frame)
        if reason is None:
            return None
        if link_id == self.usb_link or msg_id in ACCEPT_UNSIGNED:
            return None  # accept_unsigned_callback
        self.counters[reason] += 1
        return reason

    def _verify(self, frame: bytes) -> str | None:
        if len(frame) < 12 + 13 or frame[0] != 0xFD or not frame[2] & 0x01:
            return "unsigned"
        link_id = frame[-13]
        tstamp = int.from_bytes(frame[-12:-6], "little")
        digest = hashlib.sha256(self.key + frame[:-6]).digest()[:6]  # type: ignore[operator]
        if digest != frame[-6:]:
            return "bad_signature"
        stream = (link_id, frame[5], frame[6])
        last = self.streams.get(stream)
        if last is None:
            if len(self.streams) >= MAX_STREAMS:
                return "no_signing_streams"
            if tstamp + ONE_MINUTE < self.timestamp:
                return "old_timestamp"
        elif tstamp <= last:
            return "replay"
        self.streams[stream] = tstamp
        if tstamp > self.tx.timestamp:
            self.tx.timestamp = tstamp
        return None


def load_key_bytes(data: bytes) -> bytes:
    """A 32-byte key from file contents: raw 32 bytes, 64 hex digits, else SHA-256 of the text (MAVProxy passphrase)."""
    if len(data) == 32:
        return data
    text = data.decode("utf-8", errors="replace").strip()
    try:
        key = bytes.fromhex(text)
        if len(key) == 32:
            return key
    except ValueError:
        pass
    if not text:
        raise ValueError("signing key file is empty")
    return hashlib.sha256(text.encode()).digest()


