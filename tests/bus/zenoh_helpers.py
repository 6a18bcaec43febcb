"""Shared pieces of the Zenoh bus tests on loopback: unique swarm names, a state payload, the shipped
profiles patched for this machine, and an exchange until every bus has heard all the others."""

from __future__ import annotations

import asyncio
import socket
import threading
import time
import uuid
from pathlib import Path

from shiner_uav.bus.neighbours import NeighbourTable
from shiner_uav.bus.wire import WIRE_VERSION, FlightState, StateMessage, encode_state
from shiner_uav.bus.zenoh_bus import ZenohBus
from shiner_uav.config import config_dir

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
