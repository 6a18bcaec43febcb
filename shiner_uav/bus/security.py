"""Signatures on the bus: sign on publish, verify on receive, before anything decodes a message.

Every state, status, ack and command is wrapped in the envelope of `shiner_uav.bus.envelope`
and signed with Ed25519 (`cryptography`) by its sender: a drone with its own key, the
operator with the operator key. A receiver checks, cheapest first, and counts each refusal:

====================  ================================================================
``bad_key``           not a key of the scheme (keyexpr.parse_key), or another swarm
``oversized``         longer than envelope.MAX_ENVELOPE_BYTES
``unsigned``          a bare message without envelope (an --insecure sender, an attacker)
``malformed``         neither: too short, wrong tag, stamp out of range
``unknown_sender``    no roster entry for the key's sysid (or no operator key, for cmd/)
``revoked``           the roster entry is revoked
``replayed``          stamp not above the last accepted stamp on that key (or our own
                      messages echoed back to us)
``late`` / ``early``  the stamp is implausible for that sender's clock (clocks.py)
``rate_limited``      more signature checks than `verify_rate_hz` for that sender: a flood
                      of forgeries costs a bounded amount of CPU
``bad_signature``     the signature does not verify
====================  ================================================================

Not a refusal: with `min_interval_s` > 0, a message on a key whose last verified message is
younger than that is skipped unverified (``decimated``): at 100 neighbours at 5 Hz a drone
stepping once a second needs far fewer than 500 signature checks a second. Only a verified
message starts the interval, so a forger cannot make the genuine sender's messages skipped.

Replay windows and the decimation interval are kept per *logical* key (`BusKey.logical`:
``state/<sysid>`` for a state in any cell), so a state recorded in one cell and replayed
after its sender moved on is ``replayed``, while the signature covers the full key (a state
cannot be moved to another cell).

Only a message that passed every check changes any state (the last stamp per key, the
sender's clock estimate): a forger's huge stamp or sequence number changes nothing, and the
real sender is never locked out by it. Replay windows are per key and kept for the
receiver's lifetime (not reset when a neighbour goes stale); a sender's stamps never go
back because the Signer persists a floor (as ArduPilot saves its MAVLink signing timestamp
every 30 s, libraries/GCS_MAVLink/GCS_Signing.cpp, and raises it to GPS time), so a
rebooted drone whose clock restarted in 1970 is still heard.

Decided: one operator session signs at a time (two ground stations sharing the operator key
must keep their clocks within the window, or the later one's commands count as replayed).
"""

from __future__ import annotations

import logging
import time
from collections import OrderedDict
from typing import Callable, Hashable, NamedTuple

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from shiner_uav.bus import envelope
from shiner_uav.bus.clocks import ClockWindow, SenderClocks
from shiner_uav.bus.errors import WireError
from shiner_uav.bus.keyexpr import parse_key, validate_swarm
from shiner_uav.keys.roster import OPERATOR, Roster

log = logging.getLogger(__name__)

REJECTIONS = ("bad_key", "oversized", "unsigned", "malformed", "unknown_sender", "revoked", "replayed",
              "late", "early", "rate_limited", "bad_signature")
NOT_REJECTIONS = ("verified", "decimated", "superseded")
COUNTER_NAMES = (*NOT_REJECTIONS, *REJECTIONS)


class Rejected(Exception):
    """A payload refused by the Verifier; `reason` is one of REJECTIONS."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


def _unix_us() -> int:
    return time.time_ns() // 1000


def _mono_us() -> int:
    return time.monotonic_ns() // 1000


class Signer:
    """Signs payloads for one identity (a sysid, or "operator") with strictly increasing stamps.

    The stamp clock is the unix clock in microseconds read once at start (raised to
    `floor_us`, the last persisted stamp plus a margin, if that is later), then advanced by the
    monotonic clock: a step of the unix clock while running (NTP, GPS time arriving) neither
    stops the stamps nor makes them jump. Each stamp is at least the previous one + 1.
    `persist(stamp_us)` is called at most every `persist_every_s` of stamp time, so the floor
    survives a restart.
    """

    def __init__(
        self,
        identity: int | str,
        private_key: Ed25519PrivateKey,
        *,
        unix_us: Callable[[], int] = _unix_us,
        mono_us: Callable[[], int] | None = None,
        floor_us: int = 0,
        persist: Callable[[int], None] | None = None,
        persist_every_s: float = 10.0,
    ) -> None:
        self.identity = identity
        self._key = private_key
        self.public_key = private_key.public_key()
        # with an injected unix clock and no monotonic one, the unix clock drives both (tests)
        self._mono_us = mono_us or (unix_us if unix_us is not _unix_us else _mono_us)
        start_unix = unix_us()
        self.shift_us = max(0, int(floor_us) - start_unix)
        self._origin_us = start_unix + self.shift_us - self._mono_us()
        self.last_stamp_us = 0
        self._persist = persist
        self._persist_every_us = int(persist_every_s * 1e6)
        self._persisted_us = -(2**63)
        self.signed = 0

    def next_stamp(self) -> int:
        """The next stamp (microseconds), strictly above the previous one."""
        stamp = max(self.last_stamp_us + 1, self._origin_us + self._mono_us())
        self.last_stamp_us = stamp
        if self._persist is not None and stamp - self._persisted_us >= self._persist_every_us:
            self._persisted_us = stamp
            self._persist(stamp)
        return stamp

    def sign(self, key: str, body: bytes) -> bytes:
        """The envelope of `body` for key expression `key`, signed."""
        head_and_body = envelope.head(self.next_stamp()) + body
        self.signed += 1
        return head_and_body + self._key.sign(envelope.signed_bytes(key, head_and_body))


class Candidate(NamedTuple):
    """A signed payload that passed every check of `Verifier.precheck`, its signature not yet
    verified (`Verifier.complete`); received on `key` at monotonic `received_s`."""

    key: str
    channel: str
    logical: str
    sender: Hashable
    stamp_us: int
    head_and_body: bytes
    body: bytes
    signature: bytes
    received_s: float
    received_unix_s: float


class _Bucket:
    """A token bucket: `rate_hz` refill, `burst` capacity (monotonic seconds)."""

    __slots__ = ("tokens", "at_s")

    def __init__(self, burst: float, at_s: float) -> None:
        self.tokens = burst
        self.at_s = at_s


class VerifiedSignatures:
    """Signatures already verified in this process, shared by the Verifiers of the agents of
    a host-mode process (many of them hear the same message: the Ed25519 check is done once).

    An entry is the exact (sender's public key, signed bytes, signature) that verified: a
    payload passes on a hit only if all three are identical, so nothing unverified ever
    passes, and each Verifier still applies its own replay window, clock window and rate
    limit first. Bounded: the least recently used of `capacity` entries go first. One loop
    thread (no lock).
    """

    def __init__(self, capacity: int = 8192) -> None:
        self.capacity = int(capacity)
        self._entries: OrderedDict[bytes, tuple[bytes, bytes]] = OrderedDict()
        self.counters = {"hits": 0, "misses": 0}

    def known(self, public_raw: bytes, signed: bytes, signature: bytes) -> bool:
        entry = self._entries.get(signature)
        if entry is not None and entry[0] == public_raw and entry[1] == signed:
            self._entries.move_to_end(signature)
            self.counters["hits"] += 1
            return True
        self.counters["misses"] += 1
        return False

    def add(self, public_raw: bytes, signed: bytes, signature: bytes) -> None:
        self._entries[signature] = (public_raw, signed)
        self._entries.move_to_end(signature)
        while len(self._entries) > self.capacity:
            self._entries.popitem(last=False)


class Verifier:
    """Checks signed payloads against a roster (see the module docstring for the order).

    `own`: this endpoint's Signer, so that our own messages echoed back are ``replayed``.
    `window`: the clock plausibility window for stamps. `verify_rate_hz` / `verify_burst`:
    the signature checks allowed per sender (a drone sends ~7 messages/s). `min_interval_s`:
    skip messages on a key verified less than this long ago (0: verify every message).
    `signatures`: a VerifiedSignatures shared with the other agents of this process.
    """

    def __init__(
        self,
        swarm: str,
        roster: Roster,
        *,
        own: Signer | None = None,
        window: ClockWindow | None = None,
        verify_rate_hz: float = 50.0,
        verify_burst: float = 50.0,
        min_interval_s: float = 0.0,
        signatures: VerifiedSignatures | None = None,
    ) -> None:
        self.swarm = validate_swarm(swarm)
        self.signatures = signatures
        self.min_interval_s = float(min_interval_s)
        self._last_verified_s: dict[str, float] = {}
        self.own = own
        self.clocks = SenderClocks(window)
        self.verify_rate_hz = float(verify_rate_hz)
        self.verify_burst = float(verify_burst)
        self.counters: dict[str, int] = dict.fromkeys(COUNTER_NAMES, 0)
        self._last_stamp: dict[str, int] = {}
        self._buckets: dict[Hashable, _Bucket] = {}
        self.set_roster(roster)

    def set_roster(self, roster: Roster) -> None:
        """Use a new roster (after `keys add` / `keys revoke`); public keys are parsed once."""
        if roster.swarm != self.swarm:
            raise ValueError(f"roster is for swarm {roster.swarm!r}, not {self.swarm!r}")
        keys: dict[Hashable, Ed25519PublicKey] = {}
        raw: dict[Hashable, bytes] = {}
        revoked: set[Hashable] = set()
        senders: list[Hashable] = [*roster.drones, OPERATOR]
        for sender in senders:
            entry = roster.entry(sender)  # type: ignore[arg-type]
            if entry is None:
                continue
            if entry.revoked:
                revoked.add(sender)
                self.clocks.forget(sender)
            else:
                keys[sender] = Ed25519PublicKey.from_public_bytes(entry.public_key)
                raw[sender] = bytes(entry.public_key)
        self.roster = roster
        self._keys = keys
        self._raw_keys = raw
        self._revoked = revoked

    def _reject(self, reason: str) -> Rejected:
        self.counters[reason] += 1
        return Rejected(reason)

    def _take_token(self, sender: Hashable, now_s: float) -> bool:
        bucket = self._buckets.get(sender)
        if bucket is None:
            bucket = self._buckets[sender] = _Bucket(self.verify_burst, now_s)
        bucket.tokens = min(self.verify_burst, bucket.tokens + (now_s - bucket.at_s) * self.verify_rate_hz)
        bucket.at_s = now_s
        if bucket.tokens < 1.0:
            return False
        bucket.tokens -= 1.0
        return True

    def verify(self, key: str, payload: bytes, now_s: float, now_unix_s: float) -> bytes:
        """The message inside `payload` received on `key` at monotonic `now_s`, if genuine;
        raises Rejected (and counts it) otherwise."""
        return self.complete(self.precheck(key, payload, now_s, now_unix_s), now_s)

    def precheck(self, key: str, payload: bytes, now_s: float, now_unix_s: float) -> Candidate:
        """Every check but the signature (and the rate limit that guards it), at receipt:
        the cheap refusals are counted at once, the rest waits for `complete`."""
        try:
            parsed = parse_key(key, self.swarm)
        except WireError:
            raise self._reject("bad_key") from None
        if len(payload) > envelope.MAX_ENVELOPE_BYTES:
            raise self._reject("oversized")
        parts = envelope.split(payload)
        if parts is None:
            raise self._reject("unsigned" if envelope.looks_unsigned(payload) else "malformed")
        stamp_us, head_and_body, body, signature = parts
        sender = parsed.sender
        public_key = self._keys.get(sender)
        if public_key is None:
            raise self._reject("revoked" if sender in self._revoked else "unknown_sender")
        logical = parsed.logical
        last = self._last_stamp.get(logical)
        if last is not None and stamp_us <= last:
            raise self._reject("replayed")
        if self.own is not None and sender == self.own.identity and stamp_us <= self.own.last_stamp_us:
            raise self._reject("replayed")
        verdict = self.clocks.check(sender, stamp_us / 1e6, now_s)
        if verdict is not None:
            raise self._reject(verdict)
        return Candidate(key, parsed.channel, logical, sender, stamp_us, head_and_body, body, signature, now_s, now_unix_s)

    def complete(self, cand: Candidate, now_s: float) -> bytes:
        """The body of a candidate that passed `precheck` (at `cand.received_s`), once its
        signature verifies; `now_s` is the time of this check (the rate limit runs on it).
        Raises Rejected otherwise. Only here does anything change: the stamp window and the
        sender's clock estimate take the candidate's receipt times."""
        logical, sender, stamp_us = cand.logical, cand.sender, cand.stamp_us
        last = self._last_stamp.get(logical)
        if last is not None and stamp_us <= last:
            raise self._reject("replayed")  # another message of that key was verified meanwhile
        public_key = self._keys.get(sender)
        if public_key is None:  # revoked since its receipt
            raise self._reject("revoked" if sender in self._revoked else "unknown_sender")
        key, head_and_body, body, signature = cand.key, cand.head_and_body, cand.body, cand.signature
        if self.min_interval_s > 0 and now_s - self._last_verified_s.get(logical, -1e18) < self.min_interval_s:
            self.counters["decimated"] += 1
            raise Rejected("decimated")
        if not self._take_token(sender, now_s):
            raise self._reject("rate_limited")
        signed = envelope.signed_bytes(key, head_and_body)
        shared = self.signatures
        if shared is None or not shared.known(self._raw_keys[sender], signed, signature):
            try:
                public_key.verify(signature, signed)
            except InvalidSignature:
                raise self._reject("bad_signature") from None
            if shared is not None:
                shared.add(self._raw_keys[sender], signed, signature)
        self._last_stamp[logical] = stamp_us
        self._last_verified_s[logical] = now_s
        rx_s, rx_unix_s = cand.received_s, cand.received_unix_s
        was_large = self.clocks.counters["large_offset"]
        self.clocks.accept(sender, stamp_us / 1e6, rx_s, rx_unix_s)
        if self.clocks.counters["large_offset"] != was_large:
            log.warning("clock of %s is %.1f s off this computer's clock (signing stamps); still heard",
                        sender if sender == OPERATOR else f"sysid {sender}",
                        self.clocks.offset_s(sender, rx_s, rx_unix_s) or 0.0)
        self.counters["verified"] += 1
        return body

    def rejected_total(self) -> int:
        """All refusals so far (for a status message's `rejected`)."""
        return sum(v for k, v in self.counters.items() if k not in NOT_REJECTIONS)


class BusSecurity:
    """What a bus endpoint needs to sign and verify; `insecure()` for quick local runs.

    Build it with `shiner_uav.keys.keyring.Keyring.bus_security` (which reads the key files)
    or directly from a Signer and a Roster (tests).
    """

    def __init__(self, signer: Signer | None, roster: Roster | None, *, window: ClockWindow | None = None,
                 verify_rate_hz: float = 50.0, min_interval_s: float = 0.0,
                 signatures: VerifiedSignatures | None = None) -> None:
        if (signer is None) != (roster is None):
            raise ValueError("a secure bus needs both a signer and a roster (or neither: insecure)")
        self.signer = signer
        self.roster = roster
        self.window = window
        self.verify_rate_hz = verify_rate_hz
        self.min_interval_s = min_interval_s
        self.signatures = signatures
        """Host mode: one VerifiedSignatures for every agent of the process (set it on each
        agent's BusSecurity before opening its bus)."""

    @classmethod
    def insecure(cls) -> BusSecurity:
        """Unsigned messages, nothing verified: only for local test runs."""
        return cls(None, None)

    @property
    def secure(self) -> bool:
        return self.signer is not None

    def verifier(self, swarm: str) -> Verifier:
        """A Verifier for this endpoint (secure mode only)."""
        assert self.roster is not None
        return Verifier(swarm, self.roster, own=self.signer, window=self.window,
                        verify_rate_hz=self.verify_rate_hz, verify_burst=self.verify_rate_hz,
                        min_interval_s=self.min_interval_s, signatures=self.signatures)


INSECURE_WARNING = ("INSECURE BUS: messages on shiner/%s/** are neither signed nor verified; any host on "
                    "the network can steer this swarm. Use a keyring (shiner-uav keys init) for flight.")


def warn_insecure(swarm: str, who: str) -> None:
    """The loud start-up line of an insecure endpoint."""
    log.warning("%s: " + INSECURE_WARNING, who, swarm)
