"""The mock field test: mock vehicles, one agent process per vehicle, a swarm flight, and its record.

Sequence: write the run's files into --out (agent config, field, layout, mock
faults), start the mock vehicles (one or K mock-vehicle processes) and wait for
their readiness line, start one `shiner-uav agent --sysid i` per vehicle, wait
until every agent is up and stepping, let the swarm run T steps, wait for the
agents to land, disarm and exit, stop the mocks. Any unexpected death, a
timeout or Ctrl-C ends the flight early: the agents get SIGTERM (they land),
vehicles left in the air are landed over a GCS link, everything is stopped
(see procs.py for why nothing can outlive the orchestrator).
"""

from __future__ import annotations

import asyncio
import json
import os
import secrets
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import msgspec
import numpy as np
import psutil

from shiner_uav.field.procs import Child, Supervisor
from shiner_uav.field.progress import Progress, snapshot
from shiner_uav.field.records import END_PHASES, START_PHASES, SWARM_PHASES, FieldState
from shiner_uav.field.scenario import Scenario, agent_config_table, dump_toml

READY_PREFIX = "mock-vehicle: ready"
MOCK_BOOT = "import sys; from mock_vehicle.cli import main; sys.exit(main())"
AGENT_BOOT = "import sys; from shiner_uav.cli import main; sys.exit(main())"
ROUTER_BOOT = (
    "import sys, threading, zenoh; s = zenoh.open(zenoh.Config.from_file(sys.argv[1])); "
    "print('zenoh router: ready', flush=True); threading.Event().wait()"
)
TICK_S = 0.25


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
    # "peer": the agents' own Zenoh peer mesh (default config, as on real drones). "router": one
    # Zenoh router process on loopback and the agents as its clients (N sessions instead of N^2/2).
    zenoh: str = "peer"
    mock_cmd: list[str] | None = None  # replaces `python -c <mock-vehicle main>` (tests use stand-ins)
    agent_cmd: list[str] | None = None  # replaces `python -c <shiner-uav main> agent`


@dataclass
class RunResult:
    """What the run produced, before analysis: state, files, timings, resources, and why it ended."""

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


def free_port_block(count: int, low: int = 20000, high: int = 60000) -> int:
    """A base port P with P .. P+count-1 free for UDP on 127.0.0.1 (checked by binding)."""
    import random
    import socket

    rng = random.Random()
    for _ in range(200):
        base = rng.randrange(low, high - count)
        socks = []
        try:
            for p in range(base, base + count):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", p))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free block of UDP ports found")


def free_tcp_port() -> int:
    """A free TCP port on 127.0.0.1 (the kernel's pick)."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def chunks(n: int, k: int) -> list[range]:
    """Split sysids 1..n into k contiguous, nearly equal ranges."""
    k = max(1, min(k, n))
    bounds = np.linspace(0, n, k + 1).round().astype(int)
    return [range(int(a) + 1, int(b) + 1) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]


class ResourceMonitor:
    """CPU seconds and resident memory of the children, sampled with psutil."""

    def __init__(self) -> None:
        self._procs: dict[int, tuple[str, psutil.Process]] = {}
        self.cpu_s: dict[int, float] = {}
        self.rss_peak_b: dict[int, int] = {}
        self.total_rss_peak_b = 0
        self.marks: dict[str, float] = {}

    def add(self, child: Child, kind: str) -> None:
        try:
            self._procs[child.pid] = (kind, psutil.Process(child.pid))
        except psutil.Error:
            pass

    def sample(self) -> None:
        total = 0
        for pid, (_, proc) in self._procs.items():
            try:
                with proc.oneshot():
                    t = proc.cpu_times()
                    rss = proc.memory_info().rss
            except psutil.Error:
                continue
            self.cpu_s[pid] = t.user + t.system
            self.rss_peak_b[pid] = max(self.rss_peak_b.get(pid, 0), rss)
            total += rss
        self.total_rss_peak_b = max(self.total_rss_peak_b, total)

    def cpu_by_kind(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for pid, (kind, _) in self._procs.items():
            out[kind] = out.get(kind, 0.0) + self.cpu_s.get(pid, 0.0)
        return out

    def mark(self, name: str) -> None:
        """Remember the total CPU seconds now (e.g. at the first and last step)."""
        self.sample()
        self.marks[name] = sum(self.cpu_s.values())
        self.marks[name + "_wall"] = time.monotonic()

    def report(self, vehicles: int) -> dict[str, Any]:
        by_kind = self.cpu_by_kind()
        total = sum(by_kind.values())
        out: dict[str, Any] = {
            "cpu_s_total": total,
            "cpu_s_agents": by_kind.get("agent", 0.0),
            "cpu_s_mocks": by_kind.get("mock", 0.0),
            "cpu_s_per_vehicle": total / max(1, vehicles),
            "rss_peak_mb_total": self.total_rss_peak_b / 2**20,
            "rss_peak_mb_per_agent": (np.mean([self.rss_peak_b[p] for p, (k, _) in self._procs.items()
                                               if k == "agent" and p in self.rss_peak_b]) / 2**20
                                      if any(k == "agent" for k, _ in self._procs.values()) else None),
        }
        if "swarm_start" in self.marks and "swarm_end" in self.marks:
            wall = self.marks["swarm_end_wall"] - self.marks["swarm_start_wall"]
            cpu = self.marks["swarm_end"] - self.marks["swarm_start"]
            out["swarming_cpu_cores"] = cpu / wall if wall > 0 else None
            out["swarming_cpu_cores_per_vehicle"] = cpu / wall / max(1, vehicles) if wall > 0 else None
        return out


class Orchestrator:
    """One field run. Create, then `await run()`; the RunResult says what happened."""

    def __init__(self, scenario: Scenario, opts: FieldOptions) -> None:
        self.sc = scenario
        self.spec = scenario.spec
        self.opts = opts
        self.out = opts.out
        self.sysids = list(range(1, opts.vehicles + 1))
        self.state = FieldState(sysids=self.sysids, steps=opts.steps)
        self.sup = Supervisor(grace_s=self.spec.timeouts.grace_s)
        self.res = ResourceMonitor()
        self.agents: dict[int, Child] = {}
        self.mocks: list[Child] = []
        self.router: Child | None = None
        self.swarm = opts.swarm or f"field-{os.getpid()}-{secrets.token_hex(3)}"
        self.base_port = opts.base_port or free_port_block(2 * opts.vehicles)
        self.gcs_base_port = self.base_port + opts.vehicles
        self.router_port = free_tcp_port() if opts.zenoh == "router" else 0
        self._wake = asyncio.Event()
        self._signals = 0
        self._abort = ""
        self._events_pos: dict[Path, int] = {}
        self._gcs_tasks: dict[int, asyncio.Task[bool]] = {}
        self._progress = Progress("off", sys.stderr, "")
        self.darkest = np.asarray(scenario.field.darkest_ne_m, dtype=float)
        self.spawn = self.spec.layout.positions(opts.vehicles)
        self.result = RunResult(state=self.state, spawn_ne_m=self.spawn, truth_paths=[], events_paths=[])

    # -- files ----------------------------------------------------------------------------
    def write_files(self) -> None:
        """The run's inputs, in --out: agent config, field, per-mock layout, mock faults."""
        for sub in ("agents", "mock"):
            (self.out / sub).mkdir(parents=True, exist_ok=True)
        table = agent_config_table(self.sc, self.opts.vehicles)
        (self.out / "agent.toml").write_text(dump_toml(table))
        (self.out / "field.toml").write_text(dump_toml({"field": self.spec.field}))
        if self.spec.mock.faults:
            (self.out / "mock" / "faults.toml").write_text(dump_toml(self.spec.mock.faults))
        for sysid in self.sysids:
            (self.out / "agents" / str(sysid)).mkdir(exist_ok=True)
        if self.opts.zenoh == "router":
            endpoint = f"tcp/127.0.0.1:{self.router_port}"
            (self.out / "zenoh-router.json5").write_text(json.dumps(
                {"mode": "router", "listen": {"endpoints": [endpoint]},
                 "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}}, indent=2))
            (self.out / "zenoh-client.json5").write_text(json.dumps(
                {"mode": "client", "connect": {"endpoints": [endpoint]},
                 "scouting": {"multicast": {"enabled": False}}}, indent=2))

    def mock_argv(self, j: int, ids: range) -> list[str]:
        first = ids[0]
        layout = self.out / "mock" / f"layout-{j}.toml"
        layout.write_text(dump_toml({"spawn_ne_m": [[float(n), float(e)] for n, e in self.spawn[first - 1: ids[-1]]]}))
        o = self.spec.origin
        argv = (self.opts.mock_cmd or [self.opts.python, "-c", MOCK_BOOT]) + [
            "--sysid", str(first), "--count", str(len(ids)),
            "--mavlink", f"udpin:127.0.0.1:{self.base_port + first - 1}",
            "--mavlink", f"udpin:127.0.0.1:{self.gcs_base_port + first - 1}",
            "--autopilot", self.opts.autopilot,
            "--origin", f"{o.lat_deg},{o.lon_deg},{o.alt_m}",
            "--layout", str(layout),
            "--field", str(self.out / "field.toml"),
            "--sensor-rate-hz", str(self.spec.mock.sensor_rate_hz),
            "--record", str(self.out / "mock" / f"truth-{j}.csv"),
            "--record-rate-hz", str(self.spec.mock.record_rate_hz),
            "--events", str(self.out / "mock" / f"events-{j}.jsonl"),
            "--seed", str(self.opts.seed + 1000 * j),
        ]
        for name, value in self.spec.mock.params.items():
            argv += ["--param", f"{name}={value:g}"]
        if self.spec.mock.faults:
            argv += ["--faults", str(self.out / "mock" / "faults.toml")]
        self.result.truth_paths.append(self.out / "mock" / f"truth-{j}.csv")
        self.result.events_paths.append(self.out / "mock" / f"events-{j}.jsonl")
        return argv

    def agent_argv(self, sysid: int) -> list[str]:
        return (self.opts.agent_cmd or [self.opts.python, "-c", AGENT_BOOT, "agent"]) + [
            "--sysid", str(sysid),
            "--connect", f"udpout:127.0.0.1:{self.base_port + sysid - 1}",
            "--config", str(self.out / "agent.toml"),
            "--swarm", self.swarm,
            "--steps", str(self.opts.steps),
            "--seed", str(self.opts.seed),
            "--record", str(self.out / "agents" / str(sysid)),
            "--log-format", "json",
            "--backend", self.opts.backend,
            "--wait-swarm", str(self.opts.vehicles),
        ] + (["--zenoh-config", str(self.out / "zenoh-client.json5")] if self.opts.zenoh == "router" else [])

    # -- signals ----------------------------------------------------------------------------
    def _on_signal(self, signum: int) -> None:
        self._signals += 1
        self.result.interrupted = True
        if self._signals == 1:
            self._fail(f"interrupted ({signal.Signals(signum).name})")
        else:  # a second Ctrl-C: no more patience
            self.sup.kill_all_now()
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

    # -- event sources ---------------------------------------------------------------------------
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
                    self.state.mock_line(line)
            self._events_pos[path] = pos + end

    def _agent_sink(self, sysid: int) -> Callable[[str], None]:
        def sink(line: str) -> None:
            ev = self.state.agent_line(sysid, line)
            if ev is not None and ev.get("event") in ("step", "exit", "failsafe"):
                self._wake.set()
        return sink

    # -- the run ----------------------------------------------------------------------------------
    async def run(self, progress: Progress) -> RunResult:
        installed = self._install_signals()
        self._progress = progress
        t0 = time.monotonic()
        try:
            self.write_files()
            await self._fly(progress)
        finally:
            self.state.phase = "stopping"
            progress.update(snapshot(self.state, self.darkest))
            await self._stop_everything()
            self._poll_events()
            for sig in installed:
                asyncio.get_running_loop().remove_signal_handler(sig)
            self.sup.close()
            self.result.timings["wall_s"] = time.monotonic() - t0
            self.result.resources = self.res.report(self.opts.vehicles)
            self.result.abort_reason = self._abort
            self.result.agent_codes = {i: c.returncode for i, c in self.agents.items()}
            self.result.mock_codes = [c.returncode for c in self.mocks]
            self.state.phase = "done"
            progress.update(snapshot(self.state, self.darkest))
        return self.result

    def _tick(self, progress: Progress) -> None:
        self._poll_events()
        self.res.sample()
        progress.update(snapshot(self.state, self.darkest))

    async def _sleep_tick(self) -> None:
        try:
            await asyncio.wait_for(self._wake.wait(), TICK_S)
        except asyncio.TimeoutError:
            pass
        self._wake.clear()

    async def _fly(self, progress: Progress) -> None:
        t = self.result.timings
        start = time.monotonic()
        # 1. mock vehicles
        self.state.phase = "starting mocks"
        ready_waits = []
        for j, ids in enumerate(chunks(self.opts.vehicles, self.opts.mock_processes)):
            ready: asyncio.Future[str] = asyncio.get_running_loop().create_future()

            def on_line(line: str, ready: asyncio.Future[str] = ready) -> None:
                if line.startswith(READY_PREFIX) and not ready.done():
                    ready.set_result(line)

            child = await self.sup.spawn(f"mock-{j}", self.mock_argv(j, ids), log_path=self.out / "mock" / f"mock-{j}.log",
                                         stderr_path=self.out / "mock" / f"mock-{j}.stderr.log", on_line=on_line)
            self.mocks.append(child)
            self.res.add(child, "mock")
            ready_waits.append((child, ready))
        deadline = time.monotonic() + self.spec.timeouts.ready_s
        for child, ready in ready_waits:
            while not ready.done():
                if self._abort:
                    return
                if child.returncode is not None:
                    self._fail(f"{child.name} exited with status {child.returncode} before it was ready (see {self.out / 'mock'})")
                    return
                if time.monotonic() > deadline:
                    self._fail(f"{child.name} not ready after {self.spec.timeouts.ready_s:g} s")
                    return
                self._tick(progress)
                await asyncio.sleep(0.05)
        t["mocks_ready_s"] = time.monotonic() - start
        if self.opts.zenoh == "router":
            ready_line: asyncio.Future[str] = asyncio.get_running_loop().create_future()
            router = await self.sup.spawn(
                "zenoh-router", [self.opts.python, "-c", ROUTER_BOOT, str(self.out / "zenoh-router.json5")],
                log_path=self.out / "zenoh-router.log", stderr_path=self.out / "zenoh-router.stderr.log",
                on_line=lambda line: ready_line.done() or ready_line.set_result(line))
            self.router = router
            self.res.add(router, "router")
            try:
                await asyncio.wait_for(asyncio.shield(ready_line), self.spec.timeouts.ready_s)
            except asyncio.TimeoutError:
                self._fail(f"zenoh router not ready after {self.spec.timeouts.ready_s:g} s")
                return

        # 2. agents
        self.state.phase = "starting agents"
        for sysid in self.sysids:
            while self._starting() >= self.spec.timeouts.start_concurrency and not self._abort:
                await self._sleep_tick()
                self._tick(progress)
                self._check_children()
            if self._abort:
                return
            d = self.out / "agents" / str(sysid)
            child = await self.sup.spawn(f"agent-{sysid}", self.agent_argv(sysid), log_path=d / "agent.log",
                                         stderr_path=d / "agent.stderr.log", on_line=self._agent_sink(sysid),
                                         nice=self.opts.agent_nice)
            self.agents[sysid] = child
            self.res.add(child, "agent")
        t["agents_started_s"] = time.monotonic() - start
        self.state.phase = "taking off"

        # 3. monitor until every agent has exited
        agents_started = time.monotonic()
        swarm_started: float | None = None
        swarm_done: float | None = None
        last_progress = (0, time.monotonic())
        faults = self.spec.faults
        while True:
            await self._sleep_tick()
            self._tick(progress)
            now = time.monotonic()
            if self._abort:
                return
            self._check_children()
            if self._abort:
                return
            live = [i for i, c in self.agents.items() if c.returncode is None]
            tracks = self.state.tracks
            if swarm_started is None:
                if all(tracks[i].steps or tracks[i].phase in SWARM_PHASES for i in live) and live and \
                        any(tracks[i].steps for i in live):
                    swarm_started = now
                    last_progress = (self.state.current_step(), now)
                    t["swarm_start_s"] = now - start
                    self.res.mark("swarm_start")
                    self.state.phase = "swarming"
                elif now - agents_started > self.spec.timeouts.takeoff_s:
                    slow = [i for i in live if not (tracks[i].steps or tracks[i].phase in SWARM_PHASES)]
                    self._fail(f"take-off timeout: {len(slow)} vehicle(s) not ready after "
                                   f"{self.spec.timeouts.takeoff_s:g} s (sysid {ids_text(slow)})")
                    return
            if swarm_started is not None and swarm_done is None:
                k = self.state.current_step()
                if k != last_progress[0]:
                    last_progress = (k, now)
                stall_s = max(30.0, 10 * self.spec.rule.dt_s)
                if now - last_progress[1] > stall_s and live:
                    self._fail(f"swarm stalled at step {k} for {stall_s:g} s")
                    return
                if all(tracks[i].phase in END_PHASES for i in live):
                    swarm_done = now
                    t["swarm_end_s"] = now - start
                    self.res.mark("swarm_end")
                    self.state.phase = "landing"
            if faults.kill_sysid and faults.kill_sysid in self.agents:
                victim = self.agents[faults.kill_sysid]
                last = tracks[faults.kill_sysid].last_step
                if not victim.killed and victim.returncode is None and last is not None and last.k >= faults.kill_at_step:
                    self.sup.kill(victim)
                    self.result.killed.append(faults.kill_sysid)
                    msg = f"fault: SIGKILLed agent {faults.kill_sysid} at step {last.k}; landing it over the GCS link"
                    self.state.notes.append(msg)
                    progress.note(msg)
                    self._gcs_land(faults.kill_sysid)
            if swarm_done is not None and live and now - swarm_done > self.spec.timeouts.landing_s:
                self._fail(f"landing timeout: agent(s) {ids_text(live)} still running "
                               f"{self.spec.timeouts.landing_s:g} s after the last step")
                return
            if not live:
                if swarm_done is None:
                    swarm_done = now
                    self.res.mark("swarm_end")
                t["agents_done_s"] = now - start
                return

    def _fail(self, reason: str) -> None:
        """End the flight early for `reason` (the first reason wins) and say so at once."""
        if not self._abort:
            self._abort = reason
            self.state.notes.append(f"aborting: {reason}")
            self._progress.note(f"aborting: {reason}")

    def _starting(self) -> int:
        """Agents running but not yet past arming (see FieldTimeouts.start_concurrency)."""
        return sum(1 for i, c in self.agents.items()
                   if c.returncode is None and self.state.tracks[i].phase in START_PHASES)

    def _check_children(self) -> None:
        """Abort on a mock that exited, or an agent that died or gave up unexpectedly."""
        for child in self.mocks + ([self.router] if self.router else []):
            if child.returncode is not None and not child.stopping:
                self._fail(f"{child.name} exited with status {child.returncode} mid-flight")
                return
        faults = self.spec.faults
        for sysid, child in self.agents.items():
            code = child.returncode
            track = self.state.tracks[sysid]
            if code is None or track.process_code is not None:
                continue
            track.process_code = code
            if child.killed:
                continue
            finished = track.last_step is not None and track.last_step.k >= self.opts.steps - 1
            if code == 0 and finished:
                continue
            why = track.exit_reason or "no reason given"
            if faults.exempt(sysid):
                msg = f"agent {sysid} exited with status {code} ({why}): expected fault"
                self.state.notes.append(msg)
                self._gcs_land(sysid)
                continue
            self._fail(f"agent {sysid} exited with status {code} ({why})")
            self._gcs_land(sysid)
            return

    def _gcs_land(self, sysid: int) -> None:
        """Land `sysid` over its GCS link in the background (its agent is gone)."""
        from shiner_uav.field.gcs import command_land

        if sysid in self._gcs_tasks:
            return

        async def land() -> bool:
            await asyncio.sleep(0.5)
            ok = await asyncio.to_thread(command_land, f"udpout:127.0.0.1:{self.gcs_base_port + sysid - 1}", sysid)
            msg = f"GCS: NAV_LAND to vehicle {sysid} {'accepted' if ok else 'not accepted'}"
            self.state.notes.append(msg)
            if ok:
                self.result.gcs_landed.append(sysid)
            return ok

        self._gcs_tasks[sysid] = asyncio.create_task(land())

    async def _stop_everything(self) -> None:
        """Agents first (SIGTERM: they land), then vehicles still armed are landed, then the mocks."""
        running = [c for c in self.agents.values() if c.returncode is None]
        if running:
            self.state.phase = "landing (stopping agents)"
            grace = self.spec.timeouts.landing_s if self._signals < 2 else 0.5
            await self._stop_with_progress(running, grace)
        self._poll_events()
        for sysid in sorted(self.state.armed_sysids() & set(self.sysids)):
            if self.mocks and all(m.returncode is None for m in self.mocks):
                self._gcs_land(sysid)
        if self._gcs_tasks:
            self.state.phase = "landing (GCS)"
            deadline = time.monotonic() + self.spec.timeouts.landing_s
            while time.monotonic() < deadline and self._signals < 2:
                self._poll_events()
                accepted = {i for i, t in self._gcs_tasks.items() if t.done() and not t.cancelled() and t.result()}
                pending = [t for t in self._gcs_tasks.values() if not t.done()]
                if not pending and not (self.state.armed_sysids() & accepted):
                    break
                if any(m.returncode is not None for m in self.mocks):
                    break
                await asyncio.sleep(TICK_S)
                self._progress.update(snapshot(self.state, self.darkest))
            for task in self._gcs_tasks.values():
                if not task.done():
                    task.cancel()
            await asyncio.gather(*self._gcs_tasks.values(), return_exceptions=True)
        self.res.sample()
        self.state.phase = "stopping mocks"
        await self.sup.stop_all(lambda c: (c in self.mocks or c is self.router) and c.returncode is None,
                                grace_s=self.spec.timeouts.grace_s)
        for c in self.sup.children:  # anything else still there
            if c.returncode is None:
                await self.sup.stop(c, 1.0)
        for child in self.agents.values():
            await self.sup.wait(child)
        for sysid, child in self.agents.items():
            if self.state.tracks[sysid].process_code is None:
                self.state.tracks[sysid].process_code = child.returncode

    async def _stop_with_progress(self, children: list[Child], grace_s: float) -> None:
        for c in children:
            c.stopping = True
            self.sup.signal_group(c, signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        while any(c.returncode is None for c in children):
            if time.monotonic() > deadline or self._signals >= 2:
                for c in children:
                    self.sup.signal_group(c, signal.SIGKILL)
                break
            await asyncio.sleep(TICK_S)
            self._poll_events()
            self.res.sample()
            self._progress.update(snapshot(self.state, self.darkest))
        for c in children:
            await self.sup.wait(c)


def ids_text(ids: list[int]) -> str:
    """'1, 2, 3' (the first ten, then how many more)."""
    shown = ", ".join(str(i) for i in ids[:10])
    return shown + (f" and {len(ids) - 10} more" if len(ids) > 10 else "")


def jsonable(obj: Any) -> Any:
    """Plain JSON data: numpy scalars and arrays unwrapped, NaN and infinities as null."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return jsonable(obj.item())
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, msgspec.Struct):
        return jsonable(msgspec.to_builtins(obj))
    return obj


def write_json(path: Path, obj: Any) -> None:
    """Write obj as indented JSON (see jsonable)."""
    path.write_text(json.dumps(jsonable(obj), indent=2, allow_nan=False) + "\n")
