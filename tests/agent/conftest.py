"""Shared helpers for the agent tests: a fake-clock agent on a fake link and a memory bus."""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field
from typing import Any

import msgspec
import pytest

from shiner_uav.agent.config import AgentConfig, agent_config_from_dict, load_agent_config
from shiner_uav.agent.runner import AgentRunner
from shiner_uav.bus.cells import cell_grid
from shiner_uav.bus.memory import MemoryBus, MemoryNetwork
from shiner_uav.clock import FakeClock
from shiner_uav.config import config_dir
from shiner_uav.core.geodesy import GeoPoint

from .fakes import FakeLink, drive, unix_of


REFERENCE = GeoPoint(lat_deg=47.397742, lon_deg=8.545594, alt_m=488.0)
"""The tests' reference point (the shipped agent.toml has none)."""


def base_config(reference: GeoPoint | None = REFERENCE, **overrides: dict[str, Any]) -> AgentConfig:
    """configs/agent.toml with some tables' keys replaced: base_config(rule={"dt_s": 0.5}), and
    the tests' reference point (reference=None: none, as shipped)."""
    cfg = load_agent_config(config_dir() / "agent.toml")
    table = msgspec.to_builtins(cfg)
    table.pop("reference", None)
    if reference is not None:
        table["reference"] = msgspec.to_builtins(reference)
    for section, values in overrides.items():
        table.setdefault(section, {}).update(values)
    return agent_config_from_dict(table, "test config")


@dataclass
class Harness:
    clock: FakeClock
    network: MemoryNetwork
    cfg: AgentConfig
    links: dict[int, FakeLink] = field(default_factory=dict)
    runners: dict[int, AgentRunner] = field(default_factory=dict)
    events: dict[int, list[dict]] = field(default_factory=dict)
    tasks: dict[int, asyncio.Task] = field(default_factory=dict)

    def add(self, sysid: int, *, start_ned=(0.0, 0.0, 0.0), steps: int | None = 5, duration_s=None,
            seed: int = 1, swarm: str = "test", cfg: AgentConfig | None = None, recorder=None,
            no_arm: bool | None = None, wait_swarm: int = 1, go_now: bool = True, unix_offset_s: float = 0.0,
            rx_loss: float = 0.0, **link_kw: Any) -> AgentRunner:
        cfg = cfg or self.cfg
        link = FakeLink(self.clock, cfg.reference or REFERENCE, start_ned=start_ned, **link_kw)
        cells = cell_grid(cfg.bus.cell_m, cfg.rule.radius_m, cfg.cell_margin_m())  # as `shiner-uav agent` opens it
        bus = MemoryBus(self.network, swarm, sysid, rx_loss=rx_loss, seed=seed * 256 + sysid,  # the bus drops
                        cells=cells)
        events: list[dict] = []
        if no_arm is None:
            no_arm = bool(link_kw.get("armed", False))
        runner = AgentRunner(cfg, sysid, link, bus, self.clock, seed=seed, steps=steps, duration_s=duration_s,
                             emit=lambda e, ev=events: ev.append({"t": self.clock.now(), **e}),
                             unix_time=unix_of(self.clock, unix_offset_s), recorder=recorder, no_arm=no_arm,
                             wait_swarm=wait_swarm, go_now=go_now)
        self.links[sysid], self.runners[sysid], self.events[sysid] = link, runner, events
        return runner

    def start(self) -> None:
        for sysid, runner in self.runners.items():
            if sysid not in self.tasks:
                self.tasks[sysid] = asyncio.ensure_future(runner.run())

    async def run(self, seconds: float, tick_s: float = 0.05, until=None) -> None:
        self.start()
        await drive(self.clock, seconds, tick_s=tick_s, until=until)

    async def run_until_done(self, seconds: float, tick_s: float = 0.05) -> dict[int, int]:
        await self.run(seconds, tick_s, until=lambda: all(t.done() for t in self.tasks.values()))
        assert all(t.done() for t in self.tasks.values()), {s: self.phases(s) for s in self.tasks}
        return {s: t.result() for s, t in self.tasks.items()}

    async def run_until(self, predicate, seconds: float, tick_s: float = 0.05) -> None:
        await self.run(seconds, tick_s, until=predicate)
        assert predicate(), {s: self.phases(s) for s in self.runners}

    def phases(self, sysid: int) -> list[str]:
        return [e["phase"] for e in self.events[sysid] if e["event"] == "phase"]

    def of(self, sysid: int, kind: str) -> list[dict]:
        return [e for e in self.events[sysid] if e["event"] == kind]

    async def stop(self) -> None:
        for task in self.tasks.values():
            if not task.done():
                task.cancel()
        for task in self.tasks.values():
            try:
                await task
            except (asyncio.CancelledError, Exception):
                pass


@pytest.fixture
def harness():
    """Build a Harness inside the test's own event loop: `async with` is not needed."""

    def make(cfg: AgentConfig | None = None) -> Harness:
        return Harness(FakeClock(), MemoryNetwork(), cfg or base_config())

    return make


def run_async(coro):
    """Run a coroutine to completion on a fresh loop (no pytest-asyncio here)."""
    return asyncio.run(coro)
