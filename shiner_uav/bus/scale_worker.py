"""One process of the scale benchmark (`python -m shiner_uav.bus.scale_bench` starts these).

Reads one JSON spec line on stdin, opens its agents' buses (one shared Zenoh session, or one
session per agent), (signed, with --secure), prints ``ready``, reads the start time t0 (unix seconds) on stdin, then
flies its agents on the deterministic paths of `Motion` for warmup_s + window_s: each agent
publishes its state at rate_hz (``set_position`` then ``publish``, as the agent does) and
offers every state it receives to its own NeighbourTable. Over the window it measures, and
prints as one JSON line: messages and payload bytes received per agent, this process's CPU
seconds (all threads), RSS, threads, Zenoh sessions and links, the publishes it managed and
how late they were, and the coverage (the share of (receiver, neighbour within r) pairs,
sampled every 0.5 s from the true positions, whose neighbour was heard within 0.5 s).
"""

from __future__ import annotations

import asyncio
import json
import math
import resource
import sys
import time
from typing import Any

import numpy as np

from shiner_uav.bus import open_bus
from shiner_uav.bus.base import Bus
from shiner_uav.bus.cells import CellGrid
from shiner_uav.bus.neighbours import NeighbourTable
from shiner_uav.bus.wire import WIRE_VERSION, FlightState, StateMessage, encode_state
from shiner_uav.bus.zenoh_session import ZenohSession, thread_count

COVERAGE_EVERY_S = 0.5
HEARD_WITHIN_S = 0.5
TICK_S = 0.02
"""The process wakes every tick and publishes every agent that is due (as a host-mode
runner would: one loop, many agents), instead of once per agent and publication."""


class Motion:
    """Agent k (sysid k + 1) starts uniformly in the side_m square (seeded) and flies straight at
    speed_mps, bouncing off the square's sides: a pure function of time, the same in every
    process, so each one knows everyone's true position without asking."""

    def __init__(self, n: int, side_m: float, speed_mps: float, seed: int) -> None:
        rng = np.random.default_rng(seed)
        self.side_m = float(side_m)
        self.start = rng.uniform(0.0, side_m, size=(n, 2))
        heading = rng.uniform(0.0, 2 * math.pi, size=n)
        self.velocity = speed_mps * np.column_stack((np.cos(heading), np.sin(heading)))

    def positions(self, t_s: float) -> np.ndarray:
        """(n, 2) north/east of every agent at t_s seconds after the start."""
        u = np.mod(self.start + self.velocity * t_s, 2 * self.side_m)
        return np.where(u <= self.side_m, u, 2 * self.side_m - u)

    def position(self, sysid: int, t_s: float) -> tuple[float, float]:
        n, e = self.positions(t_s)[sysid - 1]
        return float(n), float(e)


def security_for(spec: dict[str, Any], shared: Any) -> dict[int, Any]:
    """With spec["secure"] ("on": each agent verifies everything; "shared": the agents of
    this process share their verified signatures): a BusSecurity per own agent, with keys
    derived from the seed (every process builds the same roster); else no security."""
    if spec.get("secure", "off") == "off":
        return {}
    import hashlib

    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    from shiner_uav.bus.security import BusSecurity, Signer
    from shiner_uav.keys.roster import Roster

    raw = serialization.Encoding.Raw, serialization.PublicFormat.Raw
    keys = {s: Ed25519PrivateKey.from_private_bytes(hashlib.sha256(f"{spec['seed']}/{s}".encode()).digest())
            for s in range(1, spec["n"] + 1)}
    roster = Roster(spec["swarm"])
    for s, key in keys.items():
        roster = roster.with_drone(s, key.public_key().public_bytes(*raw))
    return {s: BusSecurity(Signer(s, keys[s]), roster, signatures=shared if spec["secure"] == "shared" else None)
            for s in spec["ids"]}


def _cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _rss_mb() -> float:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


class Worker:
    def __init__(self, spec: dict[str, Any], loop: asyncio.AbstractEventLoop) -> None:
        self.spec = spec
        self.ids: list[int] = spec["ids"]
        self.motion = Motion(spec["n"], spec["side_m"], spec["speed_mps"], spec["seed"])
        grid = CellGrid(spec["cell_m"], spec["radius_m"], spec["margin_m"]) if spec["cell_m"] > 0 else None
        from shiner_uav.bus.security import VerifiedSignatures

        self.signatures = VerifiedSignatures()
        security = security_for(spec, self.signatures)
        self.sessions: list[ZenohSession] = []
        self.buses: dict[int, Bus] = {}
        shared = ZenohSession(spec["zenoh_config"], loop) if spec["sessions"] == "shared" else None
        if shared is not None:
            self.sessions.append(shared)
        for s in self.ids:
            config = None if shared is not None else spec["zenoh_config"]
            bus = open_bus("zenoh", spec["swarm"], s, config_path=config, loop=loop, session=shared, cells=grid,
                           security=security.get(s))
            self.buses[s] = bus
            if shared is None:
                self.sessions.append(getattr(bus, "inner", bus).session)
        self.tables = {s: NeighbourTable(s, staleness_s=2.0) for s in self.ids}
        for s, bus in self.buses.items():
            table = self.tables[s]
            bus.subscribe(lambda k, p, t=table: t.offer(k, p, time.monotonic(), time.time()))

    def close(self) -> None:
        for session in self.sessions:
            session.close()

    async def fly(self, t0: float) -> dict[str, Any]:
        spec = self.spec
        period = 1.0 / spec["rate_hz"]
        start_w, end_w = t0 + spec["warmup_s"], t0 + spec["warmup_s"] + spec["window_s"]
        due = {s: t0 + ((s * 0.6180339887) % 1.0) * period for s in self.ids}  # spread over the period
        seq = dict.fromkeys(self.ids, 0)
        published = late_sum = late_max = skipped = 0
        covered = expected = 0
        snap: dict[str, Any] | None = None
        next_cov = start_w + COVERAGE_EVERY_S
        while True:
            now = time.time()
            if snap is None and now >= start_w:
                snap = self._snapshot()
            if now >= end_w:
                break
            for s in self.ids:
                if due[s] > now:
                    continue
                late = now - due[s]
                if late > period:  # a whole period behind: skip to now, counted
                    skipped += int(late / period)
                    due[s] = now
                    late = 0.0
                n, e = self.motion.position(s, now - t0)
                bus = self.buses[s]
                bus.set_position(n, e)
                bus.publish(encode_state(StateMessage(WIRE_VERSION, s, seq[s], now, n, e, -20.0, 0.0, 0.0, 0.0,
                                                      None, FlightState.SWARMING)))
                seq[s] += 1
                due[s] += period
                if snap is not None:
                    published += 1
                    late_sum += late
                    late_max = max(late_max, late)
            if snap is not None and now >= next_cov:
                c, x = self._coverage(now - t0)
                covered, expected = covered + c, expected + x
                next_cov += COVERAGE_EVERY_S
            now = time.time()
            await asyncio.sleep(max(0.0, TICK_S - (now - t0) % TICK_S))
        assert snap is not None
        end = self._snapshot()
        window = spec["window_s"]
        return {
            "agents": len(self.ids),
            "cpu_s": end["cpu_s"] - snap["cpu_s"],
            "received": end["received"] - snap["received"],
            "received_bytes": end["received_bytes"] - snap["received_bytes"],
            "published": published, "expected_published": round(len(self.ids) * window * spec["rate_hz"]),
            "skipped": skipped, "late_mean_ms": 1000 * late_sum / max(1, published), "late_max_ms": 1000 * late_max,
            "covered": covered, "expected_pairs": expected,
            "threads": thread_count(), "rss_mb": _rss_mb(), "sessions": len(self.sessions),
            "links": sum(len(s.connected_zids()) for s in self.sessions),
            "zenoh_subscribers": sum(len(s._declared) for s in self.sessions),
            "cells_per_agent": sum(len(b.subscribed_cells) for b in self.buses.values()) / len(self.ids),
            "verified": end["verified"] - snap["verified"], "signature_hits": self.signatures.counters["hits"],
            "window_s": window,
        }

    def _snapshot(self) -> dict[str, Any]:
        counters = [b.counters for b in self.buses.values()]
        return {"cpu_s": _cpu_s(),
                "received": sum(c["received"] for c in counters),
                "received_bytes": sum(c["received_bytes"] for c in counters),
                "verified": sum(c.get("verified", 0) for c in counters)}

    def _coverage(self, t_s: float) -> tuple[int, int]:
        """(neighbours within r heard within HEARD_WITHIN_S, neighbours within r) over this
        process's receivers."""
        pos = self.motion.positions(t_s)
        r = self.spec["radius_m"]
        now = time.monotonic()
        covered = expected = 0
        for s in self.ids:
            d = np.hypot(*(pos - pos[s - 1]).T)
            d[s - 1] = np.inf
            table = self.tables[s]
            for j in np.flatnonzero(d <= r):
                expected += 1
                latest = table.latest(int(j) + 1)
                covered += latest is not None and now - latest[1] <= HEARD_WITHIN_S
        return covered, expected


async def _main() -> int:
    loop = asyncio.get_running_loop()
    spec = json.loads(await loop.run_in_executor(None, sys.stdin.readline))
    worker = Worker(spec, loop)
    try:
        print("ready", flush=True)
        t0 = float(await loop.run_in_executor(None, sys.stdin.readline))
        result = await worker.fly(t0)
    finally:
        worker.close()
    print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(asyncio.run(_main()))
