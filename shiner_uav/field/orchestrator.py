"""The mock field test's event loop: runs the processes and carries out what the monitor and the injector decide.

The parts, one job each: the run's files and command lines (runfiles.py), the
process supervisor that nothing outlives (procs.py), the flight monitor that
decides (monitor.py, sans-IO), the fault injector that plays the fault plan
(injector.py, sans-IO), the operator's ground station (ground.py), MAVLink signing
(security.py), the pilot's GCS link (gcs.py), carried out by operations.py. This module only wires
them: every tick (TICK_S, or at once on an agent's step, exit or failsafe) it
reads the mocks' event files, reaps exited processes, asks the injector and the
monitor, and executes their decisions. Signals (SIGINT, SIGTERM, SIGHUP) go to
the monitor: the first lands everyone, the second kills everything.
"""

from __future__ import annotations

import asyncio
import os
import secrets
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from shiner_uav.field import monitor as m
from shiner_uav.field.hooks import Hooks, probe
from shiner_uav.field.ground import FieldStation
from shiner_uav.field.operations import Operations
from shiner_uav.field.injector import FaultInjector, Fired
from shiner_uav.field.operator import GroundOperator, SendCommand
from shiner_uav.field.procs import Child, Supervisor
from shiner_uav.field.progress import Progress, snapshot
from shiner_uav.field.records import FieldState
from shiner_uav.field.resources import ResourceMonitor
from shiner_uav.field.runfiles import RunFiles, free_port_block, free_tcp_port
from shiner_uav.field.scenario import Scenario
from shiner_uav.field.security import RunSecurity

READY_PREFIX = "mock-vehicle: ready"
TICK_S = 0.25
WAKE_EVENTS = ("step", "exit", "failsafe", "phase")


@dataclass
class FieldOptions:
    """How to run a scenario: size, seed, flavour, where to write, how to show progress."""

    out: Path
    vehicles: int
    steps: int
    seed: int
    autopilot: str
    backend: str
    mock_processes: int = 1
    base_port: int = 0  # 0: pick a free block
    progress: str = "plain"  # live | plain | off
    progress_stream: Any = sys.stderr
    python: str = sys.executable
    swarm: str = ""
    # Agents run at a higher niceness than the mocks: on one machine the mock processes are the
    # physical world and the autopilots (25 vehicles each), and the kernel's fair share would give
    # a mock no more CPU than one agent. With a hundred agents saturating two cores the mocks
    # starved first and every vehicle's position went stale at once (measured). On real drones
    # each agent has its own computer and the autopilot its own.
    agent_nice: int = 10
    # "peer": the agents' own Zenoh peer mesh (as on real drones). "router": one Zenoh router on
    # loopback and the agents as its clients (N sessions instead of N^2/2). None: the scenario's.
    zenoh: str | None = None
    mock_cmd: list[str] | None = None  # replaces `python -c <mock-vehicle main>` (tests use stand-ins)
    agent_cmd: list[str] | None = None  # replaces `python -c <shiner-uav main> agent`
    hooks: Hooks | None = None  # what the mock and agent accept (None: ask the installed ones)
    secure: bool = False  # a keyring per run, Zenoh signed, MAVLink signed (shiner_uav.field.security)
    tls: bool = False  # with secure: Zenoh over TLS + mTLS + ACL too


@dataclass
class RunResult:
    """What the run produced, before analysis: state, files, timings, resources, failures, injections."""

    state: FieldState
    spawn_ne_m: np.ndarray
    truth_paths: list[Path]
    events_paths: list[Path]
    abort_reason: str = ""
    interrupted: bool = False
    timings: dict[str, float] = field(default_factory=dict)
    resources: dict[str, Any] = field(default_factory=dict)
    agent_codes: dict[int, int | None] = field(default_factory=dict)
    mock_codes: list[int | None] = field(default_factory=list)
    gcs_landed: list[int] = field(default_factory=list)
    killed: list[int] = field(default_factory=list)
    failures: list[m.Failure] = field(default_factory=list)
    injections: list[Fired] = field(default_factory=list)
    record_dirs: dict[int, Path] = field(default_factory=dict)
    zenoh: str = "peer"
    security: dict[str, Any] = field(default_factory=lambda: {"secure": False})
    station: dict[str, int] = field(default_factory=dict)  # the ground station's bus counters


class Orchestrator(Operations):
    """One field run. Create, then `await run(progress)`; the RunResult says what happened."""

    def __init__(self, scenario: Scenario, opts: FieldOptions) -> None:
        self.sc = scenario
        spec = scenario.spec
        self.opts = opts
        zenoh = opts.zenoh or spec.zenoh
        self.files = RunFiles(
            scenario=scenario, out=opts.out, vehicles=opts.vehicles, steps=opts.steps, seed=opts.seed,
            autopilot=opts.autopilot, backend=opts.backend,
            swarm=opts.swarm or f"field-{os.getpid()}-{secrets.token_hex(3)}",
            base_port=opts.base_port or free_port_block(2 * opts.vehicles), zenoh=zenoh,
            router_port=free_tcp_port() if zenoh == "router" else 0, mock_processes=opts.mock_processes,
            hooks=opts.hooks or probe(), python=opts.python, mock_cmd=opts.mock_cmd, agent_cmd=opts.agent_cmd)
        self.state = FieldState(sysids=self.files.sysids, steps=opts.steps)
        self.state.notes.extend(self.files.hooks.notes)
        if spec.mock.boot_scale != 1.0 and not self.files.hooks.boot_scale:
            self.state.notes.append(f"the mock has no MOCK_BOOT_SCALE: boot_scale {spec.mock.boot_scale:g} not "
                                    "applied (its own boot timeline runs)")
        exits = {i: set(e.codes) for i, e in spec.exits().items()}
        o = spec.origin
        operator = GroundOperator(spec.operator, opts.steps, (o.lat_deg, o.lon_deg, o.alt_m)) \
            if self.files.operated else None
        self.monitor = m.FlightMonitor(self.state, spec.timeouts, spec.rule.dt_s, len(self.files.mock_ranges()),
                                       router=zenoh == "router", expected_exits=exits, operator=operator,
                                       signing=opts.secure, attack=spec.attack is not None and operator is not None)
        self.station: FieldStation | None = None
        self.security: RunSecurity | None = None
        self.attacker: Child | None = None
        self.injector = FaultInjector(list(spec.faults.inject))
        self.sup = Supervisor(grace_s=spec.timeouts.grace_s)
        self.res = ResourceMonitor()
        self.agents: dict[int, Child] = {}
        self.mocks: list[Child] = []
        self.routers: list[Child] = []
        self.spawn = spec.layout.positions(opts.vehicles)
        self.darkest = np.asarray(scenario.field.darkest_ne_m, dtype=float)
        self.result = RunResult(state=self.state, spawn_ne_m=self.spawn, truth_paths=self.files.truth_paths(),
                                events_paths=self.files.events_paths(), zenoh=zenoh,
                                record_dirs={i: self.files.agent_dir(i) for i in self.files.sysids})
        self._progress = Progress("off", sys.stderr, "")
        self._wake = asyncio.Event()
        self._signals: list[str] = []
        self._events_pos: dict[Path, int] = {}
        self._ready: list[int] = []
        self._router_ready = False
        self._kill_at: dict[int, float] = {}
        self._reported: set[str] = set()
        self._tasks: set[asyncio.Task[Any]] = set()
        self._t0 = 0.0
        self._attack_end = 0.0

    # -- the loop --------------------------------------------------------------------------------
    async def run(self, progress: Progress) -> RunResult:
        self._progress = progress
        installed = self._install_signals()
        self._t0 = time.monotonic()
        try:
            if self.opts.secure:
                self.security = RunSecurity.create(self.opts.out / "keys", self.files.swarm, self.files.sysids,
                                                   tls=self.opts.tls)
                self.files.security = self.security
                self.result.security = self.security.summary()
            self.files.write_inputs(self.spawn)
            await self._do(self.monitor.start(self._t0, time.time()))
            self.injector.unix_offset_s = time.time() - self._t0
            while not self.monitor.done:
                await self._sleep_tick()
                await self._step()
        finally:
            self.sup.kill_all_now()
            for child in self.sup.children:
                await self.sup.wait(child)
            for task in self._tasks:
                task.cancel()
            await asyncio.gather(*self._tasks, return_exceptions=True)
            self._poll_events()
            for sig in installed:
                asyncio.get_running_loop().remove_signal_handler(sig)
            self.sup.close()
            if self.station is not None:
                self.result.station = self.station.counters()
                self.station.close()
            if self.security is not None:
                self.result.security = self.security.summary()
            self._finish_result()
            self.state.phase = "done"
            progress.update(snapshot(self.state, self.darkest))
        return self.result

    async def _step(self) -> None:
        now = time.monotonic()
        while self._signals:
            await self._do(self.monitor.interrupt(now, self._signals.pop(0)))
        self._poll_events()
        while self._ready:
            await self._do(self.monitor.mock_ready(self._ready.pop(0), now))
        if self._router_ready and self.monitor.phase == "starting router":
            await self._do(self.monitor.router_ready(now))
        await self._reap(now)
        for fired in self.injector.poll(now, self.state, self.monitor.live()):
            await self._inject(fired)
        await self._do(self.monitor.tick(now))
        for sysid, at in list(self._kill_at.items()):
            child = self.agents.get(sysid)
            if child is not None and child.returncode is None and now > at:
                self.sup.signal_group(child, signal.SIGKILL)
                del self._kill_at[sysid]
        self.res.sample()
        self.state.phase = self.monitor.phase
        self._progress.update(snapshot(self.state, self.darkest))

    async def _sleep_tick(self) -> None:
        try:
            await asyncio.wait_for(self._wake.wait(), TICK_S)
        except asyncio.TimeoutError:
            pass
        self._wake.clear()

    async def _reap(self, now: float) -> None:
        for sysid, child in self.agents.items():
            if child.returncode is not None and child.name not in self._reported:
                self._reported.add(child.name)
                await self._do(self.monitor.agent_exited(sysid, child.returncode, now))
        for child in self.mocks + self.routers:
            if child.returncode is not None and child.name not in self._reported:
                self._reported.add(child.name)
                await self._do(self.monitor.child_exited(child.name, child.returncode, now,
                                                         expected=child.stopping or child.killed))

    # -- decisions --------------------------------------------------------------------------------
    async def _do(self, decisions: list[m.Decision]) -> None:
        for d in decisions:
            if isinstance(d, m.SpawnMocks):
                await self._spawn_mocks()
            elif isinstance(d, m.SpawnRouter):
                await self._spawn_router()
            elif isinstance(d, m.SpawnAgent):
                if await self._open_station():
                    await self._spawn_agent(d.sysid)
            elif isinstance(d, m.ProvisionSigning):
                self._spawn_task(self._provision())
            elif isinstance(d, m.SpawnAttacker):
                await self._spawn_attacker()
            elif isinstance(d, SendCommand):
                self._spawn_task(self._send_command(d))
            elif isinstance(d, m.GcsLand):
                self._gcs(d.sysid, f"landing vehicle {d.sysid} over its GCS link ({d.reason})", pilot=False)
            elif isinstance(d, m.StopAgents):
                for sysid in d.sysids:
                    child = self.agents[sysid]
                    child.stopping = True
                    self.sup.signal_group(child, signal.SIGTERM)
                    self._kill_at[sysid] = time.monotonic() + d.grace_s
                self._note(f"stopping agent(s) {', '.join(map(str, d.sysids))} ({d.reason})")
            elif isinstance(d, m.StopWorld):
                await self._stop_world()
            elif isinstance(d, m.KillAll):
                self.sup.kill_all_now()
            elif isinstance(d, m.Mark):
                self.result.timings[f"{d.name}_s"] = time.monotonic() - self._t0
                if d.name in ("swarm_start", "swarm_end"):
                    self.res.mark(d.name)
            elif isinstance(d, m.Note):
                self._note(d.text)

    def _note(self, text: str) -> None:
        self.state.notes.append(text)
        self._progress.note(text)

    async def _spawn_mocks(self) -> None:
        for j in range(len(self.files.mock_ranges())):
            def on_line(line: str, j: int = j) -> None:
                if line.startswith(READY_PREFIX):
                    self._ready.append(j)
                    self._wake.set()

            child = await self.sup.spawn(f"mock-{j}", self.files.mock_argv(j),
                                         log_path=self.opts.out / "mock" / f"mock-{j}.log",
                                         stderr_path=self.opts.out / "mock" / f"mock-{j}.stderr.log", on_line=on_line)
            self.mocks.append(child)
            self.res.add(child, "mock")

    async def _spawn_router(self) -> None:
        n = len(self.routers)
        suffix = f"-{n}" if n else ""

        def on_line(line: str) -> None:
            if line.startswith("zenoh router: ready"):
                self._router_ready = True
                self._wake.set()

        child = await self.sup.spawn(f"zenoh-router{suffix}", self.files.router_argv(),
                                     log_path=self.opts.out / f"zenoh-router{suffix}.log",
                                     stderr_path=self.opts.out / f"zenoh-router{suffix}.stderr.log", on_line=on_line)
        self.routers.append(child)
        self.res.add(child, "router")

    async def _spawn_agent(self, sysid: int) -> None:
        d = self.files.agent_dir(sysid)
        child = await self.sup.spawn(f"agent-{sysid}", self.files.agent_argv(sysid), log_path=d / "agent.log",
                                     stderr_path=d / "agent.stderr.log", on_line=self._agent_sink(sysid),
                                     nice=self.opts.agent_nice)
        self.agents[sysid] = child
        self.res.add(child, "agent")

    def _agent_sink(self, sysid: int) -> Callable[[str], None]:
        def sink(line: str) -> None:
            ev = self.monitor.agent_line(sysid, line, time.monotonic())
            if ev is not None and ev.get("event") in WAKE_EVENTS:
                self._wake.set()
        return sink

    async def _stop_world(self) -> None:
        """Stop the mocks and the router (agents still running too), then the run is over."""
        grace = 0.5 if self.monitor.signals >= 2 else self.sc.spec.timeouts.grace_s
        await self._attacker_done()
        await self.sup.stop_all(lambda c: c.returncode is None and c not in self.agents.values(), grace_s=grace)
        await self.sup.stop_all(lambda c: c.returncode is None, grace_s=1.0)
        self._poll_events()
        self.monitor.world_stopped(time.monotonic())

    # -- inputs -----------------------------------------------------------------------------------------
    def _poll_events(self) -> None:
        for path in self.result.events_paths:
            if not path.is_file():
                continue
            pos = self._events_pos.get(path, 0)
            with open(path, "rb") as fh:
                fh.seek(pos)
                data = fh.read()
            end = data.rfind(b"\n") + 1
            if end <= 0:
                continue
            for line in data[:end].decode("utf-8", "replace").splitlines():
                if line.strip():
                    self.monitor.mock_line(line)
            self._events_pos[path] = pos + end

    def _on_signal(self, signum: int) -> None:
        self._signals.append(signal.Signals(signum).name)
        if len(self._signals) + (1 if self.monitor.interrupted else 0) >= 2:
            self.sup.kill_all_now()  # no more patience, at once
        self._wake.set()

    def _install_signals(self) -> list[int]:
        loop = asyncio.get_running_loop()
        installed = []
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            try:
                loop.add_signal_handler(sig, self._on_signal, sig)
                installed.append(sig)
            except (NotImplementedError, RuntimeError, ValueError):
                pass
        return installed

    def _finish_result(self) -> None:
        r = self.result
        r.timings["wall_s"] = time.monotonic() - self._t0
        r.resources = self.res.report(self.opts.vehicles)
        r.abort_reason = self.monitor.abort_reason
        r.interrupted = self.monitor.interrupted
        r.failures = list(self.monitor.failures)
        r.agent_codes = {i: c.returncode for i, c in self.agents.items()}
        r.mock_codes = [c.returncode for c in self.mocks]
        for sysid, child in self.agents.items():
            if self.state.tracks[sysid].process_code is None:
                self.state.tracks[sysid].process_code = child.returncode
