"""The security layer on the memory bus: the neighbour table only ever sees genuine states."""

from __future__ import annotations

import logging

from shiner_uav.bus import BusSecurity, open_bus
from shiner_uav.bus.envelope import head
from shiner_uav.bus.memory import MemoryNetwork
from shiner_uav.bus.neighbours import NeighbourTable
from shiner_uav.bus.secure_bus import SecureBus
from shiner_uav.bus.wire import WIRE_VERSION, FlightState, StateMessage, encode_state
from shiner_uav.clock import FakeClock

from .secure_helpers import UNIX0, Swarm

SW = "sb"


def state(sysid: int, seq: int, t: float, north_m: float = 0.0) -> bytes:
    return encode_state(StateMessage(WIRE_VERSION, sysid, seq, t, north_m, 0.0, -10.0, 0.0, 0.0, 0.0, 0.5,
                                     FlightState.SWARMING))


def secure_pair(clock, swarm: Swarm, net: MemoryNetwork):
    buses = {}
    for sysid in (1, 2):
        buses[sysid] = open_bus("memory", SW, sysid, network=net, security=swarm.security(sysid),
                                now_s=clock.now, unix_s=swarm.unix_s(sysid))
    return buses


def test_secure_states_flow_and_attackers_are_counted_not_used():
    clock = FakeClock(0.0)
    swarm = Swarm(SW, [1, 2], clock)
    net = MemoryNetwork()
    buses = secure_pair(clock, swarm, net)
    assert isinstance(buses[1], SecureBus)
    table = NeighbourTable(1, staleness_s=2.0)
    buses[1].subscribe(lambda k, p: table.offer(k, p, clock.now(), UNIX0 + clock.now()))
    captured: list[tuple[str, bytes]] = []
    net.taps.append(lambda k, p: captured.append((k, p)))
    for k in range(20):
        clock.advance(0.2)
        t = UNIX0 + clock.now()
        buses[2].publish(state(2, k, t, north_m=float(k)))
        # the attacker: a phantom neighbour, unsigned and signed by nobody known, an impersonator
        # of sysid 2 with a huge sequence number, and replays of what it captured
        net.inject(SW, "shiner/sb/state/99", state(99, k, t))
        net.inject(SW, "shiner/sb/state/2", state(2, 2**62 + k, t, north_m=500.0))
        net.inject(SW, "shiner/sb/state/2", head(2**62 + k) + state(2, 2**62, t, 500.0) + b"\x00" * 64)
        for key, payload in captured[-3:]:
            net.inject(SW, key, payload)
    fresh = table.fresh(clock.now())
    assert [n.sysid for n in fresh] == [2] and fresh[0].seq == 19 and fresh[0].north_m == 19.0
    assert table.counters["accepted"] == 20
    c = buses[1].counters
    assert c["verified"] == 20
    assert c["rejected_unsigned"] == 40 and c["rejected_replayed"] >= 20 and c["rejected_early"] == 20
    assert c["rejected"] == sum(v for k, v in c.items() if k.startswith("rejected_"))


def test_insecure_mode_is_logged_loudly_and_keeps_unsigned_messages(caplog):
    net = MemoryNetwork()
    with caplog.at_level(logging.WARNING):
        a = open_bus("memory", SW, 1, network=net)
        b = open_bus("memory", SW, 2, network=net, security=BusSecurity.insecure())
    assert sum("INSECURE BUS" in r.getMessage() for r in caplog.records) == 2
    got = []
    b.subscribe(lambda k, p: got.append(p))
    a.publish(b"plain")
    assert got == [b"plain"]


def test_a_secure_receiver_refuses_an_insecure_sender():
    clock = FakeClock(0.0)
    swarm = Swarm(SW, [1, 2], clock)
    net = MemoryNetwork()
    secure = open_bus("memory", SW, 1, network=net, security=swarm.security(1), now_s=clock.now,
                      unix_s=swarm.unix_s(1))
    insecure = open_bus("memory", SW, 2, network=net)
    got = []
    secure.subscribe(lambda k, p: got.append(p))
    insecure.publish(state(2, 0, UNIX0))
    assert got == [] and secure.counters["rejected_unsigned"] == 1


def test_rx_loss_drops_received_payloads_seeded():
    net = MemoryNetwork()
    a = open_bus("memory", SW, 1, network=net)
    b = open_bus("memory", SW, 2, network=net, rx_loss=0.3, seed=4)
    got = []
    b.subscribe(lambda k, p: got.append(p))
    for _ in range(1000):
        a.publish(b"x")
    assert 600 < len(got) < 800 and b.counters["rx_dropped"] == 1000 - len(got)
