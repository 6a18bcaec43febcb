"""Signatures: every refusal is counted by kind and changes nothing; forgers never lock anyone out."""

from __future__ import annotations

import pytest
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from shiner_uav.bus import envelope
from shiner_uav.bus.clocks import ClockWindow
from shiner_uav.bus.keyexpr import cmd_key, state_key, status_key
from shiner_uav.bus.security import COUNTER_NAMES, REJECTIONS, Rejected, Signer, Verifier
from shiner_uav.bus.wire import WIRE_VERSION, FlightState, StateMessage, encode_state
from shiner_uav.clock import FakeClock
from shiner_uav.keys.roster import OPERATOR

from .secure_helpers import UNIX0, Swarm

SW = "sec"


def body(sysid: int, seq: int = 0) -> bytes:
    return encode_state(StateMessage(WIRE_VERSION, sysid, seq, UNIX0, 1.0, 2.0, -10.0, 0.0, 0.0, 0.0, 0.5,
                                     FlightState.SWARMING))


@pytest.fixture
def world():
    clock = FakeClock(100.0)
    swarm = Swarm(SW, [1, 2, 3], clock)
    return clock, swarm


def verifier(swarm: Swarm, own=None, **kw) -> Verifier:
    return Verifier(SW, swarm.roster, own=own, **kw)


def check(v: Verifier, clock, key: str, payload: bytes) -> str | bytes:
    try:
        return v.verify(key, payload, clock.now(), UNIX0 + clock.now())
    except Rejected as exc:
        return exc.reason


def test_a_signed_message_verifies_and_is_small(world):
    clock, swarm = world
    signer = swarm.signer(2)
    v = verifier(swarm)
    payload = signer.sign(state_key(SW, 2), body(2))
    assert check(v, clock, state_key(SW, 2), payload) == body(2)
    assert len(payload) == len(body(2)) + envelope.OVERHEAD_BYTES < 200
    assert v.counters["verified"] == 1 and v.rejected_total() == 0
    assert set(v.counters) == set(COUNTER_NAMES)


def test_each_refusal_is_counted_by_kind_and_changes_nothing(world):
    clock, swarm = world
    v = verifier(swarm, verify_rate_hz=1000.0, verify_burst=1000.0)
    s2 = swarm.signer(2)
    good = s2.sign(state_key(SW, 2), body(2))
    assert check(v, clock, state_key(SW, 2), good) == body(2)
    clock.advance(0.2)
    stranger = Signer(2, Ed25519PrivateKey.generate(), unix_us=lambda: int((UNIX0 + clock.now()) * 1e6))
    revoked = verifier(swarm)
    revoked.set_roster(swarm.roster.revoked(3))
    forged = bytearray(s2.sign(state_key(SW, 2), body(2, 1)))
    forged[-1] ^= 1
    cases = {
        "bad_key": (v, "shiner/other/state/2", s2.sign("shiner/other/state/2", body(2))),
        "oversized": (v, state_key(SW, 2), b"\xe1" + b"\x00" * 4000),
        "unsigned": (v, state_key(SW, 2), body(2, 5)),
        "malformed": (v, state_key(SW, 2), b"\xe1\x00\x01"),
        "unknown_sender": (v, state_key(SW, 9), swarm.signer(2).sign(state_key(SW, 9), body(9))),
        "revoked": (revoked, state_key(SW, 3), swarm.signer(3).sign(state_key(SW, 3), body(3))),
        "replayed": (v, state_key(SW, 2), good),
        "bad_signature": (v, state_key(SW, 2), bytes(forged)),
        # another key's valid signature: the key is part of what is signed
        "bad_signature ": (v, state_key(SW, 2), stranger.sign(state_key(SW, 2), body(2, 2))),
    }
    for name, (ver, key, payload) in cases.items():
        before = dict(ver.counters)
        last = dict(ver._last_stamp)
        assert check(ver, clock, key, payload) == name.strip(), name
        assert ver._last_stamp == last
        expected = dict(before)
        expected[name.strip()] += 1
        assert ver.counters == expected
    # and the genuine sender is still heard afterwards
    assert check(v, clock, state_key(SW, 2), s2.sign(state_key(SW, 2), body(2, 3))) == body(2, 3)


def test_a_forgers_huge_stamp_and_sequence_change_nothing(world):
    clock, swarm = world
    v = verifier(swarm)
    s2 = swarm.signer(2)
    key = state_key(SW, 2)
    assert check(v, clock, key, s2.sign(key, body(2, 1))) == body(2, 1)
    # an impersonator of sysid 2 with seq 2^62 and a stamp far in the future
    huge = envelope.head(2**62) + body(2, 2**62) + b"\x00" * 64
    assert check(v, clock, key, huge) == "early"
    close = envelope.head(s2.last_stamp_us + 1000) + body(2, 2**62) + b"\x11" * 64
    assert check(v, clock, key, close) == "bad_signature"
    for k in range(191):  # the real drone 2's later messages are all accepted
        clock.advance(0.2)
        assert check(v, clock, key, s2.sign(key, body(2, 2 + k))) == body(2, 2 + k)


def test_replays_are_refused_even_when_the_entry_went_stale_and_with_offset_clocks():
    clock = FakeClock(10.0)
    swarm = Swarm(SW, [1, 2], clock, offsets={2: -5.0})  # drone 2's clock is 5 s behind
    v = verifier(swarm)
    s2 = swarm.signer(2)
    key = state_key(SW, 2)
    captured = []
    for k in range(10):
        clock.advance(0.2)
        payload = s2.sign(key, body(2, k))
        captured.append(payload)
        assert check(v, clock, key, payload) == body(2, k)
    assert v.clocks.offset_s(2, clock.now(), UNIX0 + clock.now()) == pytest.approx(-5.0)
    clock.advance(60.0)  # drone 2 falls silent for a minute
    assert [check(v, clock, key, p) for p in captured] == ["replayed"] * 10
    clock.advance(0.2)
    assert check(v, clock, key, s2.sign(key, body(2, 11))) == body(2, 11)


def test_replay_on_another_key_is_refused(world):
    clock, swarm = world
    v = verifier(swarm)
    payload = swarm.signer(2).sign(state_key(SW, 2), body(2))
    assert check(v, clock, status_key(SW, 2), payload) == "bad_signature"


def test_own_messages_echoed_back_are_replays(world):
    clock, swarm = world
    own = swarm.signer(1)
    v = verifier(swarm, own=own)
    mine = own.sign(state_key(SW, 1), body(1))
    assert check(v, clock, state_key(SW, 1), mine) == "replayed"


def test_commands_need_the_operator_key(world):
    clock, swarm = world
    v = verifier(swarm)
    key = cmd_key(SW, "land")
    assert check(v, clock, key, swarm.signer(2).sign(key, b"\x96")) == "bad_signature"
    assert check(v, clock, key, swarm.signer(OPERATOR).sign(key, b"\x96")) == b"\x96"
    no_operator = Verifier(SW, swarm.roster.revoked(OPERATOR))
    assert check(no_operator, clock, key, swarm.signer(OPERATOR).sign(key, b"\x96")) == "revoked"


def test_a_flood_of_forgeries_costs_a_bounded_number_of_signature_checks(world):
    clock, swarm = world
    v = verifier(swarm, verify_rate_hz=50.0, verify_burst=50.0)
    s2 = swarm.signer(2)
    key = state_key(SW, 2)
    check(v, clock, key, s2.sign(key, body(2)))
    reasons = []
    for k in range(1000):  # 1000 forgeries with plausible stamps in 0.1 s
        clock.advance(0.0001)
        reasons.append(check(v, clock, key, envelope.head(s2.last_stamp_us + 10 + k) + body(2) + b"\x00" * 64))
    assert reasons.count("bad_signature") <= 60 and reasons.count("rate_limited") >= 940
    clock.advance(1.0)  # the bucket refills: the real drone is heard again
    assert check(v, clock, key, s2.sign(key, body(2, 1))) == body(2, 1)


def test_signer_stamps_increase_and_survive_a_restart_with_the_clock_back():
    unix = [UNIX0]
    saved = []
    key = Ed25519PrivateKey.generate()
    s = Signer(2, key, unix_us=lambda: int(unix[0] * 1e6), persist=saved.append, persist_every_s=10.0)
    stamps = [s.next_stamp() for _ in range(5)]  # the clock does not move: still strictly increasing
    assert stamps == sorted(set(stamps))
    unix[0] += 25.0
    last = s.next_stamp()
    assert saved and saved[-1] == last
    # restart: the companion's clock came back an hour earlier; the floor keeps stamps ahead
    unix[0] -= 3600.0
    s2 = Signer(2, key, unix_us=lambda: int(unix[0] * 1e6), floor_us=saved[-1] + 12_000_000)
    assert s2.next_stamp() > last


def test_rejection_names_are_stable():
    assert REJECTIONS == ("bad_key", "oversized", "unsigned", "malformed", "unknown_sender", "revoked",
                          "replayed", "late", "early", "rate_limited", "bad_signature")


def test_held_back_genuine_messages_are_late(world):
    clock, swarm = world
    v = verifier(swarm, window=ClockWindow(late_s=1.0))
    s2 = swarm.signer(2)
    key = state_key(SW, 2)
    held = None
    for k in range(10):
        clock.advance(0.2)
        payload = s2.sign(key, body(2, k))
        if k == 5:
            held = payload  # an attacker intercepts this one and replays it later
            continue
        assert check(v, clock, key, payload) == body(2, k)
    assert check(v, clock, key, held) == "replayed"  # newer ones were accepted already
    fresh = s2.sign(key, body(2, 20))
    clock.advance(3.0)
    assert check(v, clock, key, fresh) == "late"


def test_decimation_skips_recently_verified_keys_but_never_after_a_forgery(world):
    clock, swarm = world
    v = verifier(swarm, min_interval_s=0.4)
    s2 = swarm.signer(2)
    key = state_key(SW, 2)
    out = []
    for k in range(10):
        clock.advance(0.2)
        out.append(check(v, clock, key, s2.sign(key, body(2, k))))
    assert out.count("decimated") == 5 and v.counters["verified"] == 5 and v.rejected_total() == 0
    # a forgery right after the interval is checked (and fails); the next genuine one is verified
    clock.advance(0.5)
    assert check(v, clock, key, envelope.head(s2.last_stamp_us + 5) + body(2) + b"\x00" * 64) == "bad_signature"
    clock.advance(0.01)
    assert check(v, clock, key, s2.sign(key, body(2, 99))) == body(2, 99)


def test_a_unix_clock_step_while_running_neither_stops_nor_jumps_the_stamps():
    unix, mono = [UNIX0], [1000.0]
    s = Signer(2, Ed25519PrivateKey.generate(), unix_us=lambda: int(unix[0] * 1e6),
               mono_us=lambda: int(mono[0] * 1e6))
    first = s.next_stamp()
    mono[0] += 1.0
    unix[0] -= 60.0  # NTP steps the clock back a minute
    second = s.next_stamp()
    assert second - first == pytest.approx(1_000_000, abs=2)
    mono[0] += 1.0
    unix[0] += 3600.0  # and forward an hour
    assert s.next_stamp() - second == pytest.approx(1_000_000, abs=2)


def test_agents_of_one_process_share_verified_signatures_and_nothing_unverified_passes(world):
    from shiner_uav.bus.keyexpr import cell_state_key
    from shiner_uav.bus.security import VerifiedSignatures

    clock, swarm = world
    shared = VerifiedSignatures(capacity=4)
    a, b = verifier(swarm, signatures=shared), verifier(swarm, signatures=shared)
    key = cell_state_key(SW, 0, -1, 2)
    payload = swarm.signer(2).sign(key, body(2, 1))
    assert check(a, clock, key, payload) == body(2, 1)
    assert shared.counters == {"hits": 0, "misses": 1}
    assert check(b, clock, key, payload) == body(2, 1)  # verified once for the process
    assert shared.counters["hits"] == 1
    assert check(b, clock, key, payload) == "replayed"  # each agent keeps its own replay window
    # the same signature on other bytes (another cell, a changed body) is checked again and refused
    assert check(verifier(swarm, signatures=shared), clock, cell_state_key(SW, 0, 0, 2), payload) == "bad_signature"
    tampered = bytearray(payload)
    tampered[envelope.OVERHEAD_BYTES - envelope.SIGNATURE_BYTES + 3] ^= 1
    assert check(verifier(swarm, signatures=shared), clock, key, bytes(tampered)) in ("bad_signature", "malformed")
    # a new key for sysid 2 (the roster changed): the old entry does not vouch for it
    rotated = Swarm(SW, [1, 2, 3], clock)
    c = Verifier(SW, rotated.roster, signatures=shared)
    assert check(c, clock, key, payload) == "bad_signature"
    for seq in range(2, 10):  # bounded
        check(a, clock, key, swarm.signer(2).sign(key, body(2, seq)))
    assert len(shared._entries) <= 4
