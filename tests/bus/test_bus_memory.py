"""The in-memory bus: delivery, isolation between swarms, failure injection."""

from __future__ import annotations

import asyncio

import pytest

from shiner_uav.bus import BusError, open_bus
from shiner_uav.bus.memory import MemoryBus, MemoryNetwork
from shiner_uav.clock import FakeClock


def collect(bus):
    got: list[tuple[str, bytes]] = []
    bus.subscribe(lambda k, p: got.append((k, p)))
    return got


def test_synchronous_delivery_to_others_not_self():
    net = MemoryNetwork()
    a, b, c = (MemoryBus(net, "s", i) for i in (1, 2, 3))
    got_a, got_b, got_c = collect(a), collect(b), collect(c)
    a.publish(b"hello")
    assert got_a == []
    assert got_b == got_c == [("shiner/s/state/1", b"hello")]
    assert net.counters["delivered"] == 2


def test_swarms_are_isolated():
    net = MemoryNetwork()
    a, b = MemoryBus(net, "one", 1), MemoryBus(net, "two", 2)
    got_b = collect(b)
    a.publish(b"x")
    assert got_b == []


def test_loop_delivery_runs_callbacks_in_the_loop():
    async def main():
        net = MemoryNetwork(asyncio.get_running_loop())
        a, b = MemoryBus(net, "s", 1), MemoryBus(net, "s", 2)
        got = collect(b)
        a.publish(b"x")
        assert got == []  # scheduled, not yet run
        await asyncio.sleep(0)
        assert got == [("shiner/s/state/1", b"x")]

    asyncio.run(main())


def test_block_and_random_drop():
    net = MemoryNetwork(drop_probability=0.5, seed=1)
    a, b = MemoryBus(net, "s", 1), MemoryBus(net, "s", 2)
    got = collect(b)
    for _ in range(200):
        a.publish(b"x")
    assert 50 < len(got) < 150
    assert net.counters["dropped"] == 200 - len(got)
    net2 = MemoryNetwork()
    a2, b2, c2 = (MemoryBus(net2, "s", i) for i in (1, 2, 3))
    got_b2, got_c2 = collect(b2), collect(c2)
    net2.block(1, 2)
    a2.publish(b"x")
    assert got_b2 == [] and len(got_c2) == 1
    net2.unblock(1, 2)
    net2.block(1)
    a2.publish(b"x")
    assert got_b2 == [] and len(got_c2) == 1
    net2.unblock(1)
    a2.publish(b"x")
    assert len(got_b2) == 1 and len(got_c2) == 2


def test_delay_with_fake_clock_delivers_on_pump():
    clock = FakeClock()
    net = MemoryNetwork(clock=clock, delay_s=0.2)
    a, b = MemoryBus(net, "s", 1), MemoryBus(net, "s", 2)
    got = collect(b)
    a.publish(b"1")
    clock.advance(0.1)
    assert net.pump() == 0 and got == []
    clock.advance(0.1)
    assert net.pump() == 1 and got == [("shiner/s/state/1", b"1")]
    assert net.pending() == 0


def test_inject_and_close():
    net = MemoryNetwork()
    a = MemoryBus(net, "s", 1)
    got = collect(a)
    net.inject("s", "shiner/s/state/9", b"junk")
    assert got == [("shiner/s/state/9", b"junk")]
    a.close()
    net.inject("s", "shiner/s/state/9", b"junk")
    assert len(got) == 1
    with pytest.raises(BusError, match="closed"):
        a.publish(b"x")


def test_open_bus_factory():
    net = MemoryNetwork()
    bus = open_bus("memory", "s", 1, network=net)
    assert isinstance(bus, MemoryBus)
    with pytest.raises(BusError, match="network"):
        open_bus("memory", "s", 1)
    with pytest.raises(BusError, match="unknown bus kind"):
        open_bus("carrier-pigeon", "s", 1)
