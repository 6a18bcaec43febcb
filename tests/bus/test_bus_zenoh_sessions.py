"""The Zenoh bus on loopback: real sessions, unique swarm names per test, short timeouts. Two sessions
in one process and in two processes, other swarms unheard, the asyncio loop callbacks run on, polling."""

from __future__ import annotations

import asyncio
import os
import subprocess
import sys
import textwrap
import threading
import time

import pytest

from shiner_uav.bus import BusError, open_bus
from shiner_uav.bus.neighbours import NeighbourTable
from shiner_uav.bus.wire import FlightState
from shiner_uav.bus.zenoh_bus import ZenohBus

from .zenoh_helpers import TIMEOUT_S, ZENOH_DIR, exchange, state, unique_swarm


def test_two_sessions_in_one_process_exchange_states():
    async def main():
        swarm = unique_swarm()
        a = open_bus("zenoh", swarm, 1)  # default profile: configs/zenoh/peer.json5
        b = ZenohBus(swarm, 2, ZENOH_DIR / "peer.json5")
        try:
            tables = await exchange([a, b])
            assert a.counters["published"] > 0 and b.counters["received"] > 0
            assert tables[1].fresh(time.monotonic())[0].north_m == 2.0
            # an oversized payload arrives truncated but is still rejected as oversized
            a.publish(b"\x00" * 10_000)
            deadline = time.monotonic() + TIMEOUT_S
            while tables[2].counters["oversized"] == 0 and time.monotonic() < deadline:
                await asyncio.sleep(0.02)
            assert tables[2].counters["oversized"] == 1
            assert b.counters["truncated"] == 1
        finally:
            a.close()
            b.close()
        a.close()  # idempotent
        with pytest.raises(BusError, match="closed"):
            a.publish(b"x")

    asyncio.run(main())


def test_other_swarms_are_not_heard():
    async def main():
        a = ZenohBus(unique_swarm(), 1)
        b = ZenohBus(unique_swarm(), 2)
        got: list[str] = []
        b.subscribe(lambda k, p: got.append(k))
        try:
            for seq in range(10):
                a.publish(state(1, seq))
                await asyncio.sleep(0.05)
        finally:
            a.close()
            b.close()
        assert got == []

    asyncio.run(main())


PEER_SCRIPT = textwrap.dedent(
    """
    import asyncio, sys, time
    from shiner_uav.bus import open_bus
    from shiner_uav.bus.neighbours import NeighbourTable
    from shiner_uav.bus.wire import WIRE_VERSION, FlightState, StateMessage, encode_state

    async def main(swarm):
        bus = open_bus("zenoh", swarm, 2)
        table = NeighbourTable(2, staleness_s=5.0)
        bus.subscribe(lambda k, p: table.offer(k, p, time.monotonic(), time.time()))
        print("ready", flush=True)
        seq = 0
        reported = False
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline:
            seq += 1
            bus.publish(encode_state(StateMessage(WIRE_VERSION, 2, seq, time.time(), 5.0, 6.0, -7.0,
                                                  0.0, 0.0, 0.0, 1.0, FlightState.READY)))
            if not reported and table.fresh(time.monotonic()):
                print("heard", table.fresh(time.monotonic())[0].sysid, flush=True)
                reported = True
            await asyncio.sleep(0.05)
        bus.close()

    asyncio.run(main(sys.argv[1]))
    """
)


def test_two_processes_exchange_states_on_loopback():
    swarm = unique_swarm()
    proc = subprocess.Popen(
        [sys.executable, "-c", PEER_SCRIPT, swarm],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        assert proc.stdout.readline().strip() == "ready", proc.stderr.read() if proc.poll() is not None else ""

        async def main():
            bus = open_bus("zenoh", swarm, 1)
            table = NeighbourTable(1, staleness_s=5.0)
            bus.subscribe(lambda k, p: table.offer(k, p, time.monotonic(), time.time()))
            try:
                deadline = time.monotonic() + TIMEOUT_S
                seq = 0
                while not table.fresh(time.monotonic()) and time.monotonic() < deadline:
                    seq += 1
                    bus.publish(state(1, seq))
                    await asyncio.sleep(0.05)
                fresh = table.fresh(time.monotonic())
                assert [n.sysid for n in fresh] == [2], table.counters
                assert (fresh[0].north_m, fresh[0].flight_state) == (5.0, FlightState.READY)
                # keep publishing until the other process reports hearing us
                line: list[str] = []
                reader = threading.Thread(target=lambda: line.append(proc.stdout.readline()), daemon=True)
                reader.start()
                while reader.is_alive() and time.monotonic() < deadline + TIMEOUT_S:
                    seq += 1
                    bus.publish(state(1, seq))
                    await asyncio.sleep(0.05)
                assert line and line[0].strip() == "heard 1"
            finally:
                bus.close()

        asyncio.run(main())
    finally:
        proc.kill()
        proc.wait(timeout=10)


def test_needs_a_loop_outside_asyncio():
    with pytest.raises(BusError, match="asyncio loop"):
        ZenohBus(unique_swarm(), 1)


def test_explicit_loop_and_a_closed_loop_are_harmless():
    swarm = unique_swarm()
    other_loop = asyncio.new_event_loop()
    b = ZenohBus(swarm, 2, loop=other_loop)  # built outside any running loop
    runner = threading.Thread(target=other_loop.run_forever, daemon=True)
    runner.start()
    got: list[tuple[str, int]] = []
    b.subscribe(lambda k, p: got.append((k, threading.get_ident())))

    async def publish_until_heard():
        a = ZenohBus(swarm, 1)
        try:
            deadline = time.monotonic() + TIMEOUT_S
            while not got and time.monotonic() < deadline:
                a.publish(state(1, 1))
                await asyncio.sleep(0.05)
            assert got and got[0] == ("shiner/" + swarm + "/state/1", runner.ident)
            other_loop.call_soon_threadsafe(other_loop.stop)
            runner.join(timeout=5)
            other_loop.close()
            heard = len(got)
            for _ in range(5):  # b's loop is gone: samples for it are dropped quietly
                a.publish(state(1, 2))
                await asyncio.sleep(0.05)
            assert len(got) == heard
        finally:
            a.close()
            b.close()

    asyncio.run(publish_until_heard())


def test_poll_delivers_at_once_and_the_timed_poll_is_only_a_backstop():
    """An agent polls its bus at its ticks (ZenohBus.poll): with a long timed poll nothing is
    delivered until it does, and then everything received is, on the loop thread."""
    async def main():
        swarm = unique_swarm()
        a = open_bus("zenoh", swarm, 1)
        b = open_bus("zenoh", swarm, 2, poll_s=30.0)
        got: list[int] = []
        b.subscribe(lambda k, p: got.append(threading.get_ident()))
        try:
            deadline = time.monotonic() + TIMEOUT_S
            seq = 0
            while not got and time.monotonic() < deadline:  # discovery
                seq += 1
                a.publish(state(1, seq))
                await asyncio.sleep(0.05)
                b.poll()
            assert got, "never heard"
            before = len(got)
            for _ in range(5):
                seq += 1
                a.publish(state(1, seq))
                await asyncio.sleep(0.05)
            await asyncio.sleep(0.2)
            assert len(got) == before  # the 30 s timer did not fire: nothing delivered yet
            b.poll()
            assert len(got) == before + 5
            assert set(got) == {threading.get_ident()}
        finally:
            a.close()
            b.close()

    asyncio.run(main())
