"""The cell scheme and host mode over real Zenoh sessions on loopback (no multicast: explicit
endpoints, so other test runs on the machine are never joined)."""

from __future__ import annotations

import asyncio
import json
import math
import socket
import time
import uuid
from pathlib import Path

import pytest
import zenoh

from shiner_uav.bus import BusError, CellGrid, open_bus, open_session
from shiner_uav.bus.keyexpr import parse_key, state_key, state_wildcard
from shiner_uav.bus.neighbours import NeighbourTable
from shiner_uav.bus.wire import WIRE_VERSION, FlightState, StateMessage, decode_state, encode_state
from shiner_uav.bus.zenoh_bus import ZenohBus

from .secure_helpers import UNIX0, Swarm

TIMEOUT_S = 8.0
TICK_S = 0.05


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def profile(tmp_path: Path, name: str, *, mode: str = "peer", listen: int | None = None,
            connect: int | list[int] | None = None) -> Path:
    """Explicit endpoints only. Zenoh 1.10 peers never relay for others: every pair of peers
    that must hear each other is connected (one side listens, the other connects)."""
    ports = [connect] if isinstance(connect, int) else list(connect or [])
    config = {"mode": mode, "listen": {"endpoints": [f"tcp/127.0.0.1:{listen}"] if listen else []},
              "connect": {"endpoints": [f"tcp/127.0.0.1:{p}" for p in ports]},
              "scouting": {"multicast": {"enabled": False}}}
    if mode != "client":
        config["scouting"]["gossip"] = {"enabled": False}
    path = tmp_path / f"{name}.json5"
    path.write_text(json.dumps(config))
    return path


def state(sysid: int, seq: int, north_m: float, east_m: float, unix_s: float | None = None) -> bytes:
    return encode_state(StateMessage(WIRE_VERSION, sysid, seq, time.time() if unix_s is None else unix_s,
                                     north_m, east_m, -10.0, 0.0, 0.0, 0.0, None, FlightState.SWARMING))


async def wait_for(predicate, timeout_s: float = TIMEOUT_S) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        await asyncio.sleep(0.02)
    return predicate()


def test_both_drones_crossing_borders_hear_every_state_within_r(tmp_path):
    """A flies east through three borders; B circles A at 7 m (crossing borders all the time).
    Every state either sent while within r = 10 m of the other arrives: no gap at any border."""
    swarm = f"t{uuid.uuid4().hex[:8]}"
    port = free_port()
    grid = CellGrid(10.0, 10.0, margin_m=4.0)

    def path_a(k: int) -> tuple[float, float]:
        return 0.5, -15.0 + 0.3 * k  # 6 m/s

    def path_b(k: int) -> tuple[float, float]:
        n, e = path_a(k)
        return n + 7.0 * math.cos(2 * math.pi * k / 100), e + 7.0 * math.sin(2 * math.pi * k / 100)

    async def main():
        a = ZenohBus(swarm, 1, profile(tmp_path, "a", listen=port), cells=grid)
        b = ZenohBus(swarm, 2, profile(tmp_path, "b", connect=port), cells=grid)
        heard: dict[int, list[int]] = {1: [], 2: []}
        for me, bus in ((1, a), (2, b)):
            bus.subscribe(lambda k, p, me=me: heard[me].append(decode_state(p, parse_key(k).sysid).seq))
        paths = {1: path_a, 2: path_b}
        try:
            for bus, s in ((a, 1), (b, 2)):
                bus.set_position(*paths[s](0))
            assert await wait_for(lambda: a.connected_zids() and b.connected_zids())
            seq = 0
            while not (heard[1] and heard[2]):  # until the subscriptions are known both ways
                for bus, s in ((a, 1), (b, 2)):
                    bus.publish(state(s, 1000 + seq, *paths[s](0)))
                await asyncio.sleep(TICK_S)
                assert (seq := seq + 1) < TIMEOUT_S / TICK_S, "no exchange"
            for k in range(100):
                for bus, s in ((a, 1), (b, 2)):
                    bus.set_position(*paths[s](k))
                    bus.publish(state(s, k, *paths[s](k)))
                await asyncio.sleep(TICK_S)
            await asyncio.sleep(0.3)
        finally:
            a.close()
            b.close()
        return heard, a.counters, b.counters

    heard, ca, cb = asyncio.run(main())
    within = [k for k in range(100) if math.dist(path_a(k), path_b(k)) <= 10.0]
    assert len(within) == 100  # B never leaves A's radius
    assert set(within) <= set(heard[1]) and set(within) <= set(heard[2])
    assert ca["cell_changes"] >= 3 and cb["cell_changes"] >= 5  # both really crossed borders
    assert ca["cells_undeclared"] > 0 and cb["cells_undeclared"] > 0  # the subscriptions moved


def test_a_far_drone_receives_nothing_and_the_ground_hears_every_cell(tmp_path):
    swarm = f"t{uuid.uuid4().hex[:8]}"
    port = free_port()
    grid = CellGrid(20.0, 20.0, margin_m=1.0)

    async def main():
        port1 = free_port()
        ground = ZenohBus(swarm, None, profile(tmp_path, "g", listen=port), cells=grid)
        near = {1: ZenohBus(swarm, 1, profile(tmp_path, "d1", listen=port1, connect=port), cells=grid),
                2: ZenohBus(swarm, 2, profile(tmp_path, "d2", connect=[port, port1]), cells=grid)}
        far = ZenohBus(swarm, 3, profile(tmp_path, "d3", connect=[port, port1]), cells=grid)
        flat = ZenohBus(swarm, 4, profile(tmp_path, "d4", connect=[port, port1]))  # a scheme-1 sender
        table = NeighbourTable(0, staleness_s=5.0)
        ground.subscribe(lambda k, p: table.offer(k, p, time.monotonic(), time.time()))
        got_far: list[str] = []
        far.subscribe(lambda k, p: got_far.append(k))
        got_near: list[str] = []
        near[1].subscribe(lambda k, p: got_near.append(k))
        where = {1: (0.0, 0.0), 2: (5.0, -12.0), 3: (500.0, 500.0)}
        everyone = [ground, *near.values(), far, flat]
        try:
            for s, bus in (*near.items(), (3, far)):
                bus.set_position(*where[s])
            seq = 0
            ok = False
            while not ok and seq < TIMEOUT_S / TICK_S:
                seq += 1
                for s, bus in (*near.items(), (3, far)):
                    bus.publish(state(s, seq, *where[s]))
                flat.publish(state(4, seq, 0.0, 0.0))
                await asyncio.sleep(TICK_S)
                ok = len(table.fresh(time.monotonic())) == 4 and any(k.endswith("/2") for k in got_near)
            await asyncio.sleep(0.2)
        finally:
            for bus in everyone:
                bus.close()
        return table, got_far, got_near, far.counters

    table, got_far, got_near, far_counters = asyncio.run(main())
    assert sorted(n.sysid for n in table.fresh(time.monotonic())) == [1, 2, 3, 4]
    assert got_far == [] and far_counters["received"] == 0
    assert {parse_key(k).sysid for k in got_near} == {2}  # not 3 (far), not 4 (another scheme)


def test_host_mode_agents_share_one_session_hear_each_other_and_a_remote_never_their_own_echo(tmp_path):
    swarm = f"t{uuid.uuid4().hex[:8]}"
    port = free_port()
    clock = type("RealClock", (), {"now": staticmethod(time.monotonic)})()
    keys = Swarm(swarm, [1, 2, 3, 4], clock)

    async def main():
        session = open_session(profile(tmp_path, "host", listen=port))
        local = {s: open_bus("zenoh", swarm, s, session=session, security=keys.security(s),
                             unix_s=keys.unix_s(s)) for s in (1, 2, 3)}
        remote = open_bus("zenoh", swarm, 4, config_path=profile(tmp_path, "remote", connect=port),
                          security=keys.security(4), unix_s=keys.unix_s(4))
        raw_seen: dict[int, list[str]] = {s: [] for s in (1, 2, 3)}
        for s in (1, 2, 3):  # under the signatures: what each endpoint's Zenoh layer delivers
            local[s].inner.listen(state_wildcard(swarm), lambda k, p, s=s: raw_seen[s].append(k))
        tables = {s: NeighbourTable(s, staleness_s=5.0) for s in (1, 2, 3, 4)}
        everyone = {**local, 4: remote}
        for s, bus in everyone.items():
            bus.subscribe(lambda k, p, s=s: tables[s].offer(k, p, time.monotonic(), keys.unix_s(s)()))
        try:
            seq = 0
            while seq < TIMEOUT_S / TICK_S:
                seq += 1
                for s, bus in everyone.items():
                    bus.publish(state(s, seq, float(s), 0.0, keys.unix_s(s)()))
                await asyncio.sleep(TICK_S)
                if all(len(t.fresh(time.monotonic())) == 3 for t in tables.values()):
                    break
            await asyncio.sleep(0.2)
            echoes = {s: sum(k == state_key(swarm, s) for k in raw_seen[s]) for s in raw_seen}
            heard_raw = {s: len(raw_seen[s]) for s in raw_seen}
            local[2].put(state_key(swarm, 3), state(3, 10**6, 9.0, 9.0, keys.unix_s(2)()))  # 2 signs as 3
            await asyncio.sleep(0.3)
            zids = remote.inner.connected_zids()
            shared_subscribers = session.counters["subscribers_declared"]
            local[2].close()  # one agent leaves: the others keep going
            before = tables[1].counters["accepted"]
            for _ in range(5):
                local[3].publish(state(3, seq := seq + 1, 3.0, 0.0, keys.unix_s(3)()))
                await asyncio.sleep(TICK_S)
            await asyncio.sleep(0.2)
            after = tables[1].counters["accepted"]
        finally:
            session.close()
            remote.close()
        return tables, echoes, heard_raw, zids, shared_subscribers, local, before, after

    tables, echoes, heard_raw, zids, shared_subscribers, local, before, after = asyncio.run(main())
    for s, table in tables.items():
        assert sorted(n.sysid for n in table.fresh(time.monotonic())) == sorted({1, 2, 3, 4} - {s})
        assert table.counters["own_sysid"] == 0
    assert echoes == {1: 0, 2: 0, 3: 0}  # never its own echo, though local delivery works:
    assert all(n >= 3 for n in heard_raw.values())
    assert len(zids) == 1  # three agents, one Zenoh session
    assert shared_subscribers == 1  # one Zenoh subscriber on state/* feeds the three agents
    assert local[1].counters["rejected_bad_signature"] >= 1  # 2's signature is not 3's:
    assert tables[1].latest(3)[0].seq < 10**6 and tables[4].latest(3)[0].seq < 10**6  # identities stay apart
    assert after > before  # 1 still hears 3 after 2 closed
    assert all(bus.inner.closed for bus in local.values())


def test_host_mode_with_cells_through_a_router(tmp_path):
    """Client sessions to one router (as `shiner-uav field --zenoh router`): a shared session
    of three agents with cells and a private one; each hears exactly the drones near it."""
    swarm = f"t{uuid.uuid4().hex[:8]}"
    port = free_port()
    grid = CellGrid(20.0, 20.0, margin_m=1.0)
    router_config = zenoh.Config.from_file(str(profile(tmp_path, "router", mode="router", listen=port)))

    async def main():
        router = zenoh.open(router_config)
        session = open_session(profile(tmp_path, "client-host", mode="client", connect=port))
        buses = {s: session.bus(swarm, s, cells=grid) for s in (1, 2, 3)}
        buses[4] = ZenohBus(swarm, 4, profile(tmp_path, "client-4", mode="client", connect=port), cells=grid)
        where = {1: (0.0, 0.0), 2: (5.0, 5.0), 3: (300.0, 300.0), 4: (3.0, -3.0)}
        heard: dict[int, set[int]] = {s: set() for s in buses}
        for s, bus in buses.items():
            bus.subscribe(lambda k, p, s=s: heard[s].add(parse_key(k).sysid))
            bus.set_position(*where[s])
        want = {1: {2, 4}, 2: {1, 4}, 3: set(), 4: {1, 2}}
        try:
            seq = 0
            while heard != want and seq < TIMEOUT_S / TICK_S:
                seq += 1
                for s, bus in buses.items():
                    bus.publish(state(s, seq, *where[s]))
                await asyncio.sleep(TICK_S)
            await asyncio.sleep(0.3)
            with pytest.raises(BusError, match="session's loop"):
                ZenohBus(swarm, 9, session=session, loop=asyncio.new_event_loop())
            with pytest.raises(BusError, match="not both"):
                ZenohBus(swarm, 9, "peer", session=session)
        finally:
            session.close()
            buses[4].close()
            router.close()
        return heard, want, buses[3].counters

    heard, want, far_counters = asyncio.run(main())
    assert heard == want
    assert far_counters["received"] == 0
