"""Lazy states on the secure bus: a state's signature is checked only when it is used, the
newest genuine one per key; a forged one is never delivered and every refusal is counted."""

from __future__ import annotations

from shiner_uav.bus import open_bus
from shiner_uav.bus.envelope import head
from shiner_uav.bus.keyexpr import cmd_key
from shiner_uav.bus.memory import MemoryNetwork
from shiner_uav.bus.neighbours import NeighbourTable
from shiner_uav.bus.wire import WIRE_VERSION, FlightState, StateMessage, encode_state
from shiner_uav.clock import FakeClock

from .secure_helpers import UNIX0, Swarm

SW = "lz"
KEY2 = f"shiner/{SW}/state/2"


def state(sysid: int, seq: int, t: float, north_m: float = 0.0) -> bytes:
    return encode_state(StateMessage(WIRE_VERSION, sysid, seq, t, north_m, 0.0, -10.0, 0.0, 0.0, 0.0, 0.5,
                                     FlightState.SWARMING))


def world(sysids=(1, 2, 3), **security):
    clock = FakeClock(0.0)
    swarm = Swarm(SW, list(sysids), clock)
    net = MemoryNetwork()
    rx = open_bus("memory", SW, 1, network=net, security=swarm.security(1, **security), now_s=clock.now,
                  unix_s=swarm.unix_s(1), lazy_states=True)
    senders = {s: open_bus("memory", SW, s, network=net, security=swarm.security(s), now_s=clock.now,
                           unix_s=swarm.unix_s(s)) for s in sysids if s != 1}
    table = NeighbourTable(1, staleness_s=2.0)
    seen: list[tuple[str, float]] = []

    def on_state(key: str, body: bytes) -> None:  # as the agent's runner does
        delay = rx.delivery_delay_s
        seen.append((key, delay))
        table.offer(key, body, clock.now() - delay, UNIX0 + clock.now() - delay)

    rx.subscribe(on_state)
    return clock, swarm, net, rx, senders, table, seen


def forged(sysid: int, stamp_us: int, t: float, north_m: float) -> bytes:
    """A well-formed envelope with a plausible stamp and a signature of zeros."""
    return head(stamp_us) + state(sysid, 10**6, t, north_m) + b"\x00" * 64


def test_only_the_newest_state_of_each_key_is_verified_and_on_its_receipt_time():
    clock, swarm, net, rx, senders, table, seen = world()
    for k in range(5):  # 5 states each from sysids 2 and 3 between two steps (5 Hz, 1 s steps)
        clock.advance(0.2)
        for s, bus in senders.items():
            bus.publish(state(s, k, UNIX0 + clock.now(), north_m=float(k)))
    assert seen == [] and rx.pending == 10 and rx.counters["verified"] == 0
    clock.advance(0.05)
    assert rx.verify_pending() == 2
    assert [(k, round(d, 6)) for k, d in seen] == [(KEY2, 0.05), (f"shiner/{SW}/state/3", 0.05)]
    c = rx.counters
    assert c["verified"] == 2 and c["superseded"] == 8 and c["rejected"] == 0
    fresh = table.fresh(clock.now())
    assert [(n.sysid, n.seq, n.north_m) for n in fresh] == [(2, 4, 4.0), (3, 4, 4.0)]
    assert [round(n.age_s, 6) for n in fresh] == [0.05, 0.05]  # age from receipt, not from the check
    assert rx.pending == 0 and rx.verify_pending() == 0


def test_a_forged_newest_state_is_never_used_and_the_genuine_one_before_it_is():
    clock, swarm, net, rx, senders, table, seen = world(sysids=(1, 2))
    clock.advance(0.2)
    senders[2].publish(state(2, 0, UNIX0 + clock.now(), north_m=1.0))
    clock.advance(0.1)
    stamp = int((UNIX0 + clock.now()) * 1e6)
    net.inject(SW, KEY2, forged(2, stamp, UNIX0 + clock.now(), 500.0))  # newer than the genuine one
    rx.verify_pending()
    assert [(n.seq, n.north_m) for n in table.fresh(clock.now())] == [(0, 1.0)]
    c = rx.counters
    assert c["rejected_bad_signature"] == 1 and c["verified"] == 1 and c["superseded"] == 0
    # only forgeries pending: nothing is delivered, the table keeps the last genuine state
    clock.advance(0.2)
    net.inject(SW, KEY2, forged(2, int((UNIX0 + clock.now()) * 1e6), UNIX0 + clock.now(), 500.0))
    assert rx.verify_pending() == 0
    assert [(n.seq, n.north_m) for n in table.fresh(clock.now())] == [(0, 1.0)]
    assert rx.counters["rejected_bad_signature"] == 2 and table.counters["accepted"] == 1
    # the genuine sender is not locked out by the forgeries' stamps
    clock.advance(0.2)
    senders[2].publish(state(2, 1, UNIX0 + clock.now(), north_m=2.0))
    assert rx.verify_pending() == 1
    assert [(n.seq, n.north_m) for n in table.fresh(clock.now())] == [(1, 2.0)]


def test_cheap_refusals_are_counted_at_receipt_and_replays_of_candidates_too():
    clock, swarm, net, rx, senders, table, seen = world(sysids=(1, 2))
    captured: list[tuple[str, bytes]] = []
    net.taps.append(lambda k, p: captured.append((k, p)))
    clock.advance(0.2)
    t = UNIX0 + clock.now()
    senders[2].publish(state(2, 0, t))
    net.inject(SW, f"shiner/{SW}/state/99", head(int(t * 1e6)) + state(99, 0, t) + b"\x00" * 64)
    net.inject(SW, KEY2, state(2, 5, t))  # unsigned
    net.inject(SW, *captured[0])  # the same stamp again, while the first is a candidate
    c = rx.counters
    assert (c["rejected_unknown_sender"], c["rejected_unsigned"], c["rejected_replayed"]) == (1, 1, 1)
    assert rx.pending == 1 and c["verified"] == 0
    rx.verify_pending()
    net.inject(SW, *captured[0])  # and once it was verified
    assert rx.counters["rejected_replayed"] == 2 and rx.pending == 0
    assert table.counters["accepted"] == 1
    assert rx.counters["rejected"] == sum(v for k, v in rx.counters.items() if k.startswith("rejected_"))


def test_a_flood_keeps_a_bounded_number_of_candidates_and_checks_within_the_rate_limit():
    clock, swarm, net, rx, senders, table, seen = world(sysids=(1, 2), verify_rate_hz=10.0)
    assert rx.max_candidates == 10
    clock.advance(0.2)
    senders[2].publish(state(2, 0, UNIX0 + clock.now(), north_m=1.0))
    base = int((UNIX0 + clock.now()) * 1e6)
    for i in range(1, 1001):  # 1000 forgeries with stamps above the genuine one
        net.inject(SW, KEY2, forged(2, base + i, UNIX0 + clock.now(), 500.0))
    assert rx.pending == 10 and rx.counters["superseded"] == 991  # the genuine one went first
    rx.verify_pending()
    c = rx.counters
    assert c["rejected_bad_signature"] == 10 and c["verified"] == 0 and table.counters["accepted"] == 0
    # the next genuine state gets through once the rate limit refilled
    clock.advance(1.0)
    senders[2].publish(state(2, 1, UNIX0 + clock.now(), north_m=2.0))
    assert rx.verify_pending() == 1 and [n.north_m for n in table.fresh(clock.now())] == [2.0]


def test_commands_are_still_verified_on_receipt():
    clock, swarm, net, rx, senders, table, seen = world(sysids=(1, 2))
    got: list[bytes] = []
    rx.listen(cmd_key(SW, "hold"), lambda k, b: got.append(b))
    operator = open_bus("memory", SW, None, network=net, security=swarm.security("operator"), now_s=clock.now,
                        unix_s=swarm.unix_s("operator"))
    clock.advance(0.2)
    operator.put(cmd_key(SW, "hold"), b"\x91\x02")
    assert got == [b"\x91\x02"] and rx.counters["verified"] == 1 and rx.pending == 0


def test_without_lazy_states_every_state_is_verified_at_once():
    clock = FakeClock(0.0)
    swarm = Swarm(SW, [1, 2], clock)
    net = MemoryNetwork()
    rx = open_bus("memory", SW, 1, network=net, security=swarm.security(1), now_s=clock.now, unix_s=swarm.unix_s(1))
    tx = open_bus("memory", SW, 2, network=net, security=swarm.security(2), now_s=clock.now, unix_s=swarm.unix_s(2))
    got = []
    rx.subscribe(lambda k, b: got.append((k, rx.delivery_delay_s)))
    for k in range(3):
        clock.advance(0.2)
        tx.publish(state(2, k, UNIX0 + clock.now()))
    assert got == [(KEY2, 0.0)] * 3 and rx.counters["verified"] == 3 and rx.verify_pending() == 0
