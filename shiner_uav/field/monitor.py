"""The field test's flight monitor: a sans-IO state machine of one run.

What the processes say and when (agent log lines, mock events, readiness, exits,
signals, the time) goes in; decisions come out: start the mocks, the router, the
agents (a few at a time), land a vehicle over its GCS link, stop agents, stop
the world, mark a moment. It never touches a process, a file or a clock: the
orchestrator executes the decisions and feeds back what happened, and the tests
drive it on a fake clock (like the agent's lifecycle).

Phases: starting mocks -> (provisioning signing) -> (starting router) ->
starting agents -> (waiting for go) -> taking off -> swarming -> landing ->
landing (GCS) -> stopping -> done. With an operator (shiner_uav.field.operator,
the ground commands of issue 9) the agents wait healthy on the ground; the go is
a decision sent once every agent waits for it, and the planned commands and the
land after T steps are decisions too; their outcomes come back as
`command_done`. With --secure every vehicle gets its MAVLink signing key
(SETUP_SIGNING) before any agent starts (`signing_done`).

Degrade, never collapse: one agent failing is a failure of the run (recorded
with its time and cause; the first one is the run's reason) but not the end of
the flight: its vehicle is landed over the GCS link and the others carry on.
The flight ends early only for a mock that died, a stalled swarm, a landing
timeout or a signal. A vehicle is landed over the GCS link only once its agent
is gone, never while an agent flies it or while it is already landing: the
ground station does not race an agent's own LAND.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from shiner_uav.field.decisions import (Decision, Failure, GcsLand, KillAll, Mark, Note, ProvisionSigning,
                                        SpawnAgent, SpawnAttacker, SpawnMocks, SpawnRouter, StopAgents, StopWorld)
from shiner_uav.field.monitor_ground import GroundPhases
from shiner_uav.field.operator import GroundOperator, SendCommand
from shiner_uav.field.output import ids_text
from shiner_uav.field.records import END_PHASES, START_PHASES, SWARM_PHASES, FieldState
from shiner_uav.field.scenario import FieldTimeouts

__all__ = ["FlightMonitor", "Decision", "Failure", "GcsLand", "KillAll", "Mark", "Note", "ProvisionSigning",
           "SendCommand", "SpawnAgent", "SpawnAttacker", "SpawnMocks", "SpawnRouter", "StopAgents", "StopWorld",
           "LANDING_MODES"]

LANDING_MODES = frozenset({"LAND", "RTL", "SMART_RTL", "AUTO_RTL"})


@dataclass
class FlightMonitor(GroundPhases):
    """One run's monitor; see the module docstring. Feed it, execute what it returns."""

    state: FieldState
    timeouts: FieldTimeouts
    dt_s: float
    mock_processes: int
    router: bool = False
    expected_exits: dict[int, set[int]] = field(default_factory=dict)  # sysid -> allowed exit codes
    operator: GroundOperator | None = None  # None: the agents take off and end on their own
    signing: bool = False  # provision MAVLink signing before the agents start
    attack: bool = False  # start the hostile process once every agent waits for the go

    phase: str = "starting mocks"
    failures: list[Failure] = field(default_factory=list)
    abort_reason: str = ""
    interrupted: bool = False
    killed: set[int] = field(default_factory=set)  # agents the fault injector SIGKILLed
    gcs_sent: dict[int, str] = field(default_factory=dict)  # sysid -> why it was landed by the GCS
    gcs_result: dict[int, bool] = field(default_factory=dict)
    marks: dict[str, float] = field(default_factory=dict)  # Mark name -> monitor time
    phase_times: dict[str, float] = field(default_factory=dict)  # phase -> when first entered
    _unix_offset: float = 0.0
    _signals: int = 0
    _mocks_ready: set[int] = field(default_factory=set)
    _router_ready: bool = False
    _spawned: set[int] = field(default_factory=set)
    _exited: dict[int, int] = field(default_factory=dict)
    _exit_at: dict[int, float] = field(default_factory=dict)
    _stopping: set[int] = field(default_factory=set)
    _since: float = 0.0
    _progress: tuple[int, float] = (0, 0.0)
    _world_dead: bool = False
    _world_stopped: bool = False
    _signed: bool = False
    _attacker: bool = False
    _start_s: float = 0.0

    # ------------------------------------------------------------------ inputs
    def start(self, now_s: float, unix_s: float) -> list[Decision]:
        self._unix_offset = unix_s - now_s
        self._since = self._start_s = now_s
        return [SpawnMocks()]

    @property
    def done(self) -> bool:
        return self.phase == "done"

    def live(self) -> list[int]:
        """Agents started and not exited."""
        return sorted(self._spawned - set(self._exited))

    def mock_ready(self, j: int, now_s: float) -> list[Decision]:
        self._mocks_ready.add(j)
        return self.tick(now_s)

    def router_ready(self, now_s: float) -> list[Decision]:
        self._router_ready = True
        return self.tick(now_s)

    def agent_line(self, sysid: int, line: str, now_s: float) -> dict[str, Any] | None:
        """Fold an agent's stdout line (the next tick acts on it); the parsed event."""
        return self.state.agent_line(sysid, line, now_unix=now_s + self._unix_offset)

    def mock_line(self, line: str) -> None:
        self.state.mock_line(line)

    def agent_killed(self, sysid: int) -> None:
        """The fault injector SIGKILLed this agent: its exit is expected."""
        self.killed.add(sysid)

    def agent_exited(self, sysid: int, code: int, now_s: float) -> list[Decision]:
        """An agent process ended with exit status `code` (negative: killed by that signal)."""
        if sysid in self._exited:
            return []
        self._exited[sysid] = code
        self._exit_at[sysid] = now_s
        track = self.state.tracks[sysid]
        track.process_code = code
        out: list[Decision] = []
        if sysid in self.killed:
            out.append(Note(f"agent {sysid} killed on purpose (status {code})"))
        elif sysid in self._stopping:
            pass  # we asked it to stop; its reason is the one we had
        else:
            finished = track.last_step is not None and track.last_step.k >= self.state.steps - 1
            allowed = self.expected_exits.get(sysid, {0})
            if code not in allowed or (code == 0 and not finished and sysid not in self.expected_exits):
                why = track.exit_reason or "no reason given"
                self._fail(now_s, sysid, "agent exit", f"agent {sysid} exited with status {code} ({why})", out)
            elif code != 0:
                out.append(Note(f"agent {sysid} exited with status {code} "
                                f"({track.exit_reason or 'no reason given'}): expected"))
        return out + self.tick(now_s)

    def child_exited(self, name: str, code: int, now_s: float, expected: bool = False) -> list[Decision]:
        """A mock ("mock-J") or the router ended; `expected` when it was stopped or killed on purpose."""
        out: list[Decision] = []
        if expected or self._world_stopped:
            return out
        if name.startswith("mock"):
            self._world_dead = True
            self._abort(now_s, 0, "mock exit", f"{name} exited with status {code} mid-flight", out)
        else:
            self._fail(now_s, 0, "router exit", f"{name} exited with status {code}", out)
        return out + self.tick(now_s)

    def interrupt(self, now_s: float, signame: str) -> list[Decision]:
        """SIGINT/SIGTERM/SIGHUP to the orchestrator: land everyone; a second one: kill everything."""
        self._signals += 1
        self.interrupted = True
        out: list[Decision] = []
        if self._signals == 1:
            self._abort(now_s, 0, "interrupted", f"interrupted ({signame})", out)
            return out + self.tick(now_s)
        self._world_stopped = True
        self.phase = "stopping"
        return [KillAll(), StopWorld("second signal")]

    def gcs_done(self, sysid: int, accepted: bool) -> list[Decision]:
        self.gcs_result[sysid] = accepted
        return [Note(f"GCS: NAV_LAND to vehicle {sysid} {'accepted' if accepted else 'not accepted'}")]

    def world_stopped(self, now_s: float) -> None:
        """The mocks and the router are gone: the run is over."""
        self.phase = "done"

    # ------------------------------------------------------------------ time
    def tick(self, now_s: float) -> list[Decision]:
        out: list[Decision] = []
        handler = {
            "starting mocks": self._tick_mocks, "provisioning signing": self._tick_signing,
            "starting router": self._tick_router, "starting agents": self._tick_agents,
            "waiting for go": self._tick_go, "taking off": self._tick_takeoff,
            "swarming": self._tick_swarming, "landing": self._tick_landing,
            "landing (stopping agents)": self._tick_landing, "landing (GCS)": self._tick_gcs,
        }.get(self.phase)
        if handler is not None:
            handler(now_s, out)
        if self.phase in ("taking off", "swarming") and self.operator is not None and not self.abort_reason:
            out.extend(self.operator.poll(now_s, self.state, self.live()))
        if self.phase in ("starting agents", "waiting for go", "taking off", "swarming", "landing",
                          "landing (stopping agents)"):
            self._gcs_for_orphans(now_s, out)
            if self._spawned and not self.live() and self.phase != "starting agents":
                self._enter_gcs_phase(now_s, out)
        return out

    def _tick_mocks(self, now_s: float, out: list[Decision]) -> None:
        if self.abort_reason:
            self._stop_world(out, self.abort_reason)
            return
        if len(self._mocks_ready) >= self.mock_processes:
            self._mark("mocks_ready", now_s, out)
            if self.signing:
                self._enter("provisioning signing", now_s)
                out.append(ProvisionSigning())
            else:
                self._after_mocks(now_s, out)
        elif now_s - self._since > self.timeouts.ready_s:
            self._abort(now_s, 0, "mock start", f"mock not ready after {self.timeouts.ready_s:g} s", out)
            self._stop_world(out, self.abort_reason)

    def _after_mocks(self, now_s: float, out: list[Decision]) -> None:
        if self.router:
            self._enter("starting router", now_s)
            out.append(SpawnRouter())
        else:
            self._enter("starting agents", now_s)
            self._tick_agents(now_s, out)

    def _tick_router(self, now_s: float, out: list[Decision]) -> None:
        if self.abort_reason:
            self._stop_world(out, self.abort_reason)
        elif self._router_ready:
            self._enter("starting agents", now_s)
            self._tick_agents(now_s, out)
        elif now_s - self._since > self.timeouts.ready_s:
            self._abort(now_s, 0, "router start", f"zenoh router not ready after {self.timeouts.ready_s:g} s", out)
            self._stop_world(out, self.abort_reason)

    def _tick_agents(self, now_s: float, out: list[Decision]) -> None:
        if self.abort_reason:
            self._enter_stopping_agents(now_s, out)
            return
        starting = sum(1 for i in self.live() if self.state.tracks[i].phase in START_PHASES)
        for sysid in self.state.sysids:
            if sysid in self._spawned:
                continue
            if starting >= self.timeouts.start_concurrency:
                return
            self._spawned.add(sysid)
            starting += 1
            out.append(SpawnAgent(sysid))
        self._mark("agents_started", now_s, out)
        if self.operator is not None:
            self._enter("waiting for go", now_s)
            self._tick_go(now_s, out)
        else:
            self._enter("taking off", now_s)

    def _airborne(self, sysid: int) -> bool:
        t = self.state.tracks[sysid]
        return bool(t.steps) or t.phase in SWARM_PHASES or t.phase in END_PHASES

    def _tick_takeoff(self, now_s: float, out: list[Decision]) -> None:
        if self.abort_reason:
            self._enter_stopping_agents(now_s, out)
            return
        live = self.live()
        tracks = self.state.tracks
        if live and all(self._airborne(i) for i in live) and any(tracks[i].steps for i in live):
            self._mark("swarm_start", now_s, out)
            self._progress = (sum(len(t.steps) for t in tracks.values()), now_s)
            self._enter("swarming", now_s)
            return
        if now_s - self._since > self.timeouts.takeoff_s:
            slow = [i for i in live if not self._airborne(i)]
            if slow:
                self._fail(now_s, slow[0], "take-off timeout",
                           f"take-off timeout: {len(slow)} vehicle(s) not swarming after "
                           f"{self.timeouts.takeoff_s:g} s (sysid {ids_text(slow)})", out)
                self._stop(slow, "take-off timeout", out)
            self._since = now_s  # the others carry on; check again after another takeoff_s

    def _tick_swarming(self, now_s: float, out: list[Decision]) -> None:
        if self.abort_reason:
            self._enter_stopping_agents(now_s, out)
            return
        live = self.live()
        reported = sum(len(t.steps) for t in self.state.tracks.values())
        if reported != self._progress[0]:
            self._progress = (reported, now_s)
        stall_s = self.timeouts.stall_s or max(30.0, 10 * self.dt_s)
        stepping = [i for i in live if self.state.tracks[i].phase not in END_PHASES]
        if stepping and now_s - self._progress[1] > stall_s:
            self._abort(now_s, 0, "stall", f"swarm stalled: no agent stepped for {stall_s:g} s "
                        f"(at step {self.state.current_step()})", out)
            self._enter_stopping_agents(now_s, out)
            return
        if all(self.state.tracks[i].phase in END_PHASES for i in live):
            self._mark("swarm_end", now_s, out)
            self._enter("landing", now_s)

    def _tick_landing(self, now_s: float, out: list[Decision]) -> None:
        if self.abort_reason and self.phase == "landing":
            self._enter_stopping_agents(now_s, out)
            return
        live = [i for i in self.live() if i not in self._stopping]
        if live and now_s - self._since > self.timeouts.landing_s:
            self._fail(now_s, live[0], "landing timeout",
                       f"landing timeout: agent(s) {ids_text(live)} still running "
                       f"{self.timeouts.landing_s:g} s after the last step", out)
            self._stop(live, "landing timeout", out)

    def _tick_gcs(self, now_s: float, out: list[Decision]) -> None:
        self._gcs_for_orphans(now_s, out)
        flying = self._armed_after_agents()
        if self._world_dead or not flying:
            self._stop_world(out, "flight over")
        elif now_s - self._since > self.timeouts.landing_s:
            self._fail(now_s, flying[0] if flying else 0, "landing timeout",
                       f"vehicle(s) {ids_text(flying)} still armed {self.timeouts.landing_s:g} s after "
                       "their agents ended", out)
            self._stop_world(out, "landing timeout")

    # ------------------------------------------------------------------ landing without racing
    def _armed_after_agents(self) -> list[int]:
        armed = self.state.armed_sysids()
        return [i for i in self.state.sysids if i in armed and i not in self.live()]

    def _gcs_for_orphans(self, now_s: float, out: list[Decision]) -> None:
        """Land, over its GCS link, a vehicle still armed whose agent has been gone gcs_land_after_s and that
        is not landing already (by then a vehicle its agent landed has disarmed: no race with its LAND)."""
        if self._world_dead:
            return
        for sysid in self._armed_after_agents():
            if sysid in self.gcs_sent or self.state.last_mode(sysid) in LANDING_MODES:
                continue
            gone_at = self._exit_at.setdefault(sysid, now_s)  # never started: gone from now on
            if now_s - gone_at < self.timeouts.gcs_land_after_s:
                continue
            why = "its agent was killed" if sysid in self.killed else "its agent is gone"
            self.gcs_sent[sysid] = why
            out.append(GcsLand(sysid, why))

    def pilot_landed(self, sysid: int, why: str) -> None:
        """The fault injector landed this vehicle as a pilot would: the GCS never lands it again."""
        self.gcs_sent.setdefault(sysid, why)

    # ------------------------------------------------------------------ helpers
    def _mark(self, name: str, now_s: float, out: list[Decision]) -> None:
        if name not in self.marks:
            self.marks[name] = now_s
            out.append(Mark(name))

    @property
    def signals(self) -> int:
        """Signals the orchestrator received so far."""
        return self._signals

    def _enter(self, phase: str, now_s: float) -> None:
        self.phase = phase
        self._since = now_s
        self.phase_times.setdefault(phase, now_s)

    def _enter_stopping_agents(self, now_s: float, out: list[Decision]) -> None:
        self._enter("landing (stopping agents)", now_s)
        grace = self.timeouts.landing_s if self._signals < 2 else 0.5
        self._stop(self.live(), self.abort_reason, out, grace)
        if not self.live():
            self._enter_gcs_phase(now_s, out)

    def _enter_gcs_phase(self, now_s: float, out: list[Decision]) -> None:
        if self.phase in ("landing (GCS)", "stopping", "done"):
            return
        if "swarm_start" in self.marks:
            self._mark("swarm_end", now_s, out)
        self._mark("agents_done", now_s, out)
        self._enter("landing (GCS)", now_s)
        self._tick_gcs(now_s, out)

    def _stop(self, sysids: list[int], reason: str, out: list[Decision], grace_s: float | None = None) -> None:
        todo = tuple(i for i in sysids if i not in self._stopping and i in self.live())
        if todo:
            self._stopping.update(todo)
            out.append(StopAgents(todo, reason, self.timeouts.landing_s if grace_s is None else grace_s))

    def _stop_world(self, out: list[Decision], reason: str) -> None:
        if not self._world_stopped:
            self._world_stopped = True
            self.phase = "stopping"
            out.append(StopWorld(reason))

    def _fail(self, now_s: float, sysid: int, what: str, detail: str, out: list[Decision]) -> None:
        self.failures.append(Failure(now_s, now_s + self._unix_offset, sysid, what, detail))
        out.append(Note(f"failure: {detail}"))

    def _abort(self, now_s: float, sysid: int, what: str, detail: str, out: list[Decision]) -> None:
        """End the flight early (the first reason wins)."""
        if not self.abort_reason:
            self.abort_reason = detail
            self._fail(now_s, sysid, what, detail, out)
            out.append(Note(f"aborting: {detail}"))

