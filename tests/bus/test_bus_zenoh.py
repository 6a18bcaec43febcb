"""The Zenoh bus on loopback: real sessions, unique swarm names per test, short timeouts."""

from __future__ import annotations

import asyncio
import os
import socket
import subprocess
import sys
import textwrap
import threading
import time
import uuid
from pathlib import Path

import pytest

from shiner_uav.bus import BusError, open_bus
from shiner_uav.bus.neighbours import NeighbourTable
from shiner_uav.bus.wire import WIRE_VERSION, FlightState, StateMessage, encode_state
from shiner_uav.bus.zenoh_bus import ZenohBus, resolve_zenoh_config
from shiner_uav.config import config_dir

import zenoh  # noqa: E402  (a dependency: missing means a broken install, not a skip)

ZENOH_DIR = config_dir() / "zenoh"
TIMEOUT_S = 8.0


def unique_swarm() -> str:
    return f"test-{uuid.uuid4().hex[:12]}"


def state(sysid: int, seq: int) -> bytes:
    return encode_state(
        StateMessage(WIRE_VERSION, sysid, seq, time.time(), float(sysid), 2.0, -10.0,
                     0.0, 0.0, 0.0, 0.5, FlightState.SWARMING)
    )


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def patched_profile(tmp_path: Path, name: str, replacements: dict[str, str]) -> Path:
    """A copy of a shipped profile with some text replaced (addresses for this machine)."""
    text = (ZENOH_DIR / f"{name}.json5").read_text()
    for old, new in replacements.items():
        assert old in text, old
        text = text.replace(old, new)
    out = tmp_path / f"{name}.json5"
    out.write_text(text)
    return out


async def exchange(buses: list[ZenohBus], timeout_s: float = TIMEOUT_S) -> dict[int, NeighbourTable]:
    """Every bus publishes at 20 Hz until every table has heard all the others."""
    loop_thread = threading.get_ident()
    tables = {bus.sysid: NeighbourTable(bus.sysid, staleness_s=5.0) for bus in buses}
    wrong_thread: list[int] = []

    def make_callback(table: NeighbourTable):
        def callback(key: str, payload: bytes) -> None:
            if threading.get_ident() != loop_thread:
                wrong_thread.append(threading.get_ident())
            table.offer(key, payload, time.monotonic(), time.time())
        return callback

    for bus in buses:
        bus.subscribe(make_callback(tables[bus.sysid]))
    want = len(buses) - 1
    deadline = time.monotonic() + timeout_s
    seq = 0
    while time.monotonic() < deadline:
        seq += 1
        for bus in buses:
            bus.publish(state(bus.sysid, seq))
        await asyncio.sleep(0.05)
        if all(len(t.fresh(time.monotonic())) == want for t in tables.values()):
            break
    assert not wrong_thread, "callbacks must run on the asyncio loop thread"
    for sysid, table in tables.items():
        heard = sorted(n.sysid for n in table.fresh(time.monotonic()))
        assert heard == sorted(b.sysid for b in buses if b.sysid != sysid), (sysid, table.counters)
        assert table.counters["own_sysid"] == 0  # no echo of own publications
    return tables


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


def test_peer_static_profile_connects_explicit_endpoints(tmp_path):
    port = free_port()
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    listener = patched_profile(tmp_path / "a", "peer-static", {
        '"tcp/0.0.0.0:7447"': f'"tcp/127.0.0.1:{port}"',
        '["tcp/10.0.0.12:7447", "tcp/10.0.0.13:7447"]': "[]",
    })
    connector = patched_profile(tmp_path / "b", "peer-static", {
        '"tcp/0.0.0.0:7447"': '"tcp/127.0.0.1:0"',
        '["tcp/10.0.0.12:7447", "tcp/10.0.0.13:7447"]': f'["tcp/127.0.0.1:{port}"]',
    })

    async def main():
        swarm = unique_swarm()
        # the connecting side starts first: the missing peer is retried in the background
        b = ZenohBus(swarm, 2, connector)
        await asyncio.sleep(0.2)
        a = ZenohBus(swarm, 1, listener)
        try:
            await exchange([a, b], timeout_s=TIMEOUT_S + 4)
        finally:
            a.close()
            b.close()

    asyncio.run(main())


def test_client_profile_goes_through_a_router(tmp_path):
    port = free_port()
    router_cfg = zenoh.Config.from_json5(
        f'{{mode: "router", listen: {{endpoints: ["tcp/127.0.0.1:{port}"]}},'
        ' scouting: {multicast: {enabled: false}, gossip: {enabled: false}}}'
    )
    router = zenoh.open(router_cfg)
    client = patched_profile(tmp_path, "client", {"tcp/127.0.0.1:7447": f"tcp/127.0.0.1:{port}"})

    async def main():
        swarm = unique_swarm()
        a, b = ZenohBus(swarm, 1, client), ZenohBus(swarm, 2, client)
        try:
            assert a.connected_zids() == [str(router.zid())]
            await exchange([a, b])
        finally:
            a.close()
            b.close()

    try:
        asyncio.run(main())
    finally:
        router.close()


def test_client_without_router_is_a_clear_error(tmp_path):
    client = patched_profile(tmp_path, "client", {"tcp/127.0.0.1:7447": f"tcp/127.0.0.1:{free_port()}"})

    async def main():
        with pytest.raises(BusError, match=f"cannot open a Zenoh session with {client}") as info:
            ZenohBus(unique_swarm(), 1, client)
        assert "\n" not in str(info.value)

    asyncio.run(main())


def test_malformed_config_names_the_file(tmp_path):
    bad = tmp_path / "bad.json5"
    bad.write_text('{ mode: "peer", listen: { endpoints: [ "tcp/127.0.0.1:0" ] \n')
    wrong = tmp_path / "wrong.json5"
    wrong.write_text('{ mode: "flying" }')

    async def main():
        for path in (bad, wrong):
            with pytest.raises(BusError, match=f"{path}: malformed Zenoh config") as info:
                ZenohBus(unique_swarm(), 1, path)
            assert "\n" not in str(info.value) and ".rs:" not in str(info.value)
        with pytest.raises(BusError, match="not found"):
            ZenohBus(unique_swarm(), 1, tmp_path / "missing.json5")
        with pytest.raises(BusError, match="unknown Zenoh profile 'nope'"):
            ZenohBus(unique_swarm(), 1, "nope")

    asyncio.run(main())


def test_unbindable_listen_endpoint_is_a_clear_error(tmp_path):
    cfg = patched_profile(tmp_path, "peer", {"tcp/[::]:0": "tcp/203.0.113.254:1"})

    async def main():
        with pytest.raises(BusError, match=f"cannot open a Zenoh session with {cfg}"):
            ZenohBus(unique_swarm(), 1, cfg)

    asyncio.run(main())


def test_needs_a_loop_outside_asyncio():
    with pytest.raises(BusError, match="asyncio loop"):
        ZenohBus(unique_swarm(), 1)


def test_named_profiles_resolve():
    for name in ("peer", "peer-static", "client"):
        path = resolve_zenoh_config(name)
        assert path == ZENOH_DIR / f"{name}.json5"
        zenoh.Config.from_file(str(path))  # every shipped profile parses
    assert resolve_zenoh_config(None) == ZENOH_DIR / "peer.json5"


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


def test_monitor_hears_a_publisher_and_never_publishes():
    import json

    swarm = unique_swarm()
    proc = subprocess.Popen(
        [sys.executable, "-m", "shiner_uav.bus", "--swarm", swarm, "--duration", "2.5", "--interval", "0.5", "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        async def main():
            bus = ZenohBus(swarm, 7)
            heard: list[str] = []
            bus.subscribe(lambda k, p: heard.append(k))
            try:
                deadline = time.monotonic() + 5
                seq = 0
                while proc.poll() is None and time.monotonic() < deadline:
                    seq += 1
                    bus.publish(state(7, seq))
                    await asyncio.sleep(0.05)
            finally:
                bus.close()
            assert heard == []  # the monitor is listen-only

        asyncio.run(main())
        out, err = proc.communicate(timeout=10)
    finally:
        proc.kill()
        proc.wait(timeout=10)
    assert proc.returncode == 0, err
    reports = [json.loads(line) for line in out.splitlines()]
    assert any(n["sysid"] == 7 and n["flight_state"] == "SWARMING" for r in reports for n in r["neighbours"])


def test_monitor_bad_arguments_are_one_line_errors():
    result = subprocess.run([sys.executable, "-m", "shiner_uav.bus", "--swarm", "a/b"],
                            capture_output=True, text=True, timeout=30)
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and "invalid swarm name" in result.stderr
    result = subprocess.run([sys.executable, "-m", "shiner_uav.bus", "--swarm", "ok", "--zenoh-config", "nope"],
                            capture_output=True, text=True, timeout=30)
    assert result.returncode == 2 and "unknown Zenoh profile 'nope'" in result.stderr


def test_monitor_with_a_keyring_verifies_and_counts(tmp_path):
    import json

    from shiner_uav.keys.keyring import Keyring

    swarm = unique_swarm()
    ring = Keyring.create(tmp_path / "ring", swarm, [7])
    proc = subprocess.Popen(
        [sys.executable, "-m", "shiner_uav.bus", "--swarm", swarm, "--duration", "2.5", "--interval", "0.5",
         "--json", "--keyring", str(ring.path)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        async def main():
            signed = open_bus("zenoh", swarm, 7, security=ring.bus_security(7))
            plain = ZenohBus(swarm, 8)
            try:
                deadline = time.monotonic() + 5
                seq = 0
                while proc.poll() is None and time.monotonic() < deadline:
                    seq += 1
                    signed.publish(state(7, seq))
                    plain.publish(state(8, seq))
                    await asyncio.sleep(0.05)
            finally:
                signed.close()
                plain.close()

        asyncio.run(main())
        out, err = proc.communicate(timeout=10)
    finally:
        proc.kill()
        proc.wait(timeout=10)
    assert proc.returncode == 0, err
    reports = [json.loads(line) for line in out.splitlines()]
    assert {n["sysid"] for r in reports for n in r["neighbours"]} == {7}
    assert reports[-1]["security"]["verified"] > 0 and reports[-1]["security"]["unsigned"] > 0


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
