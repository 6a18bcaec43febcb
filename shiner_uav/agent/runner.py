"""The agent's asyncio loop: wires link + bus + clock + lifecycle + controller.

Every tick (1 / setpoint.resend_hz, and at each due step) it reads the vehicle state,
advances the lifecycle, executes its actions (link commands as tasks, rule steps),
re-sends the current setpoint (so GUID_TIMEOUT / COM_OF_LOSS_T never fire while
healthy; nothing is sent while the lifecycle says "none") and publishes its own state
on the bus at publish_rate_hz (and right before each step, so a swarm stepping together
uses each other's positions at the step time; the schedule restarts from that one, so a
state goes out at least once a period and not twice a step). The bus is polled at each
tick and right before each step (`bus.poll`, where the bus has one): received states are
handled in the tick's wake-up, and the step uses the newest. A lazy secure bus verifies
its held states before each step and at every tick outside swarming (the ready count, the
status), so a swarming drone checks the signature of each neighbour's newest state once
per step, not of every state heard (secure_bus.py); with steps longer than half the
staleness also every half staleness, so the table stays fresh between steps.

The parts: swarm_view.py is the bus side (the neighbour table in the swarm frame, the swarm
time, its own state out), rule_steps.py the velocity (each step of the rule, the setpoint
between steps), link_commands.py the lifecycle's commands on the link, operator_bus.py the
operator's commands and status.

Time: staleness and steps run on the monotonic clock; bus stamps use the swarm time (the
companion's unix clock corrected to the autopilot's GPS time, clocks.py). The operator's
commands come in over the bus (operator_bus.py: ``cmd/*`` in, acks and a 1 Hz status out)
through `operator_command`, which returns what to acknowledge. Faults on the receive path
(`--fault-bus-rx-loss`) belong to the bus (`open_bus(rx_loss=...)`), not to the runner.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import time
from typing import Any, Callable

from shiner_uav.agent.actions import Emit
from shiner_uav.agent.clocks import ClockOffset
from shiner_uav.agent.config import AgentConfig
from shiner_uav.agent.lifecycle import Command, Exit, Lifecycle, Log, Phase, Step, Tick
from shiner_uav.agent.link_commands import execute
from shiner_uav.agent.operator_bus import OperatorBus
from shiner_uav.agent.record import FlightRecorder
from shiner_uav.agent.rule_steps import RuleSteps, Velocity
from shiner_uav.agent.sensor import LocalSensor
from shiner_uav.agent.status import OperatorAck, status_snapshot
from shiner_uav.agent.swarm_view import SwarmView
from shiner_uav.bus.base import Bus
from shiner_uav.bus.neighbours import NeighbourTable
from shiner_uav.clock import Clock
from shiner_uav.core.geodesy import GeoPoint
from shiner_uav.link.base import VehicleLink, VehicleState


class AgentRunner:
    """One agent's control loop; `await run()` returns the exit status.

    `swarm`: the swarm name of the operator's keys (default: the bus's own); with
    `require_authenticated` the bus must be a signed one (SecureBus) and only verified
    commands are obeyed (operator_bus.py)."""

    def __init__(
        self,
        cfg: AgentConfig,
        sysid: int,
        link: VehicleLink,
        bus: Bus,
        clock: Clock,
        *,
        seed: int = 0,
        steps: int | None = None,
        duration_s: float | None = None,
        no_arm: bool = False,
        wait_swarm: int = 1,
        emit: Emit | None = None,
        recorder: FlightRecorder | None = None,
        unix_time: Callable[[], float] = time.time,
        local_sensor: LocalSensor | None = None,
        go_now: bool = False,
        swarm: str | None = None,
        require_authenticated: bool = False,
    ) -> None:
        self.cfg = cfg
        self.sysid = sysid
        self.link = link
        self.bus = bus
        self.clock = clock
        self.seed = seed
        self.emit = emit or (lambda event: None)
        self.recorder = recorder
        self.unix_time = unix_time
        self.local_sensor = local_sensor
        if steps is None and duration_s is None:
            duration_s = cfg.run.duration_s  # the configured default run length
        self.lifecycle = Lifecycle(cfg, sysid, steps=steps, duration_s=duration_s, no_arm=no_arm,
                                   wait_swarm=wait_swarm, go_now=go_now)
        self._statustext_s: float | None = None
        self.started_s = clock.now()
        self.last_failsafe: tuple[str, float | None] = ("", None)
        self.resend_period_s = 1.0 / cfg.setpoint.resend_hz
        self.publish_period_s = 1.0 / cfg.bus.publish_rate_hz
        self.counters: dict[str, int] = {"setpoints": 0, "published": 0, "publish_errors": 0, "steps": 0,
                                         "deadline_misses": 0}
        self.rule = RuleSteps(cfg, sysid, seed, self.lifecycle.target_alt_m, self.resend_period_s, self.counters,
                              self.emit, self._log, recorder, steps)
        self.last_sent: Velocity | None = None
        self._next_send_s = 0.0
        self._next_publish_s = 0.0
        self._tasks: set[asyncio.Task] = set()
        self._signals: list[str] = []
        self._exit: Exit | None = None
        self.swarm_view = SwarmView(cfg, sysid, bus, clock, unix_time, lambda: self.lifecycle.reference,
                                    self.counters, self._log)
        self.operator_bus = OperatorBus(self, swarm or bus.swarm, require_authenticated=require_authenticated)  # type: ignore[attr-defined]

    # ------------------------------------------------------------------ inputs

    @property
    def ref(self) -> GeoPoint | None:
        """The swarm frame's reference point (config, the operator's go, or own home)."""
        return self.lifecycle.reference

    @property
    def table(self) -> NeighbourTable:
        """The neighbours heard on the bus (swarm_view.py)."""
        return self.swarm_view.table

    @property
    def clock_offset(self) -> ClockOffset:
        """The companion clock's offset from the autopilot's GPS time."""
        return self.swarm_view.clock_offset

    @property
    def frame_id(self) -> int:
        """The frame id of the reference point (0 while there is none)."""
        return self.swarm_view.frame_id

    def swarm_unix(self) -> float:
        """Unix time of the swarm: the companion's clock corrected to the autopilot's GPS time."""
        return self.swarm_view.swarm_unix()

    def own_ned(self, state: VehicleState) -> tuple[float, float, float] | None:
        """The vehicle's (north_m, east_m, down_m) in the swarm frame, if known."""
        return self.swarm_view.own_ned(state)

    def _track_statustext(self, state: VehicleState) -> None:
        if state.statustext_time_s is not None and state.statustext_time_s != self._statustext_s:
            self._statustext_s = state.statustext_time_s
            self._log({"event": "autopilot", "text": state.statustext})

    def operator_command(self, kind: str, *, reference: GeoPoint | None = None,
                         targets: Any = None) -> OperatorAck | None:
        """An operator's command (go | hold | resume | land | rtl) for this agent, received now.

        Returns what to acknowledge, or None when the command is not addressed to this sysid
        (no acknowledgement). Actions run on the loop; a hold's zero setpoint goes out at once."""
        if targets is not None and self.sysid not in targets:
            return None
        accepted, detail, actions = self.lifecycle.operator(kind, self.clock.now(), reference, targets)
        task = asyncio.ensure_future(self._handle(actions))
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)
        self._next_send_s = self.clock.now()
        return OperatorAck(accepted, detail, self.lifecycle.phase.value)

    def status(self) -> dict[str, Any]:
        """A snapshot for `swarm status` (see status.status_snapshot)."""
        return status_snapshot(self)

    def request_stop(self, signame: str = "SIGTERM") -> None:
        """Called from a signal handler: handled at the next tick."""
        self._signals.append(signame)

    def vehicle_state(self) -> VehicleState:
        """The link's snapshot, with a local sensor's reading in place of the MAVLink one."""
        state = self.link.state()
        if self.local_sensor is not None:
            state = dataclasses.replace(state, sensor_value=self.local_sensor.value,
                                        sensor_time_s=self.local_sensor.time_s)
        return state

    def stats(self) -> dict[str, Any]:
        """Counters of the link, the bus, the neighbour table and the loop (a "stats" event)."""
        return {"event": "stats", "link": dict(getattr(self.link, "counters", {})),
                "transport": dict(getattr(self.link, "transport_counters", {})),
                "bus": dict(getattr(self.bus, "counters", {})), "neighbours": dict(self.table.counters),
                "operator": {**self.operator_bus.counters, **self.operator_bus.endpoint.counters},
                "agent": dict(self.counters)}

    # ------------------------------------------------------------------ the loop

    async def run(self) -> int:
        """Run the lifecycle to its end; returns the process exit status."""
        if self.recorder is not None:
            self.recorder.header(sysid=self.sysid, seed=self.seed, params=self.rule.params, dt_s=self.rule.dt_s,
                                 config=self.cfg)
        if self.local_sensor is not None:
            self.local_sensor.start()
        try:
            now = self.clock.now()
            self._next_send_s = self._next_publish_s = self.operator_bus.next_status_s = now
            self.started_s = now
            await self._handle(self.lifecycle.start(now))
            while self._exit is None:
                await self._tick()
                if self._exit is not None:
                    break
                await self.clock.sleep(self._sleep_s())
        finally:
            await self._shutdown()
        assert self._exit is not None
        return self._exit.code

    def _sleep_s(self) -> float:
        now = self.clock.now()
        wake = now + self.resend_period_s
        if self.lifecycle.setpoint != "none":
            wake = min(wake, self._next_send_s)
        wake = min(wake, self._next_publish_s, self.operator_bus.next_status_s)
        step_at = self.lifecycle.next_wake_s(now)
        if step_at is not None:
            wake = min(wake, step_at)
        return max(0.0, wake - now)

    async def _tick(self) -> None:
        self.swarm_view.poll()  # what arrived since the last tick, in this wake-up
        if self.lifecycle.phase is not Phase.SWARMING or \
                self.clock.now() - self.swarm_view.verified_s >= self.cfg.bus.staleness_s / 2:
            # swarming, states are verified when a step uses them (and at least every half
            # staleness, so the table, the status and `swarm status` stay fresh between long steps)
            self.swarm_view.verify()
        while self._signals and self._exit is None:
            await self._handle(self.lifecycle.signal(self.clock.now(), self._signals.pop(0)))
        now = self.clock.now()
        state = self.vehicle_state()
        self.swarm_view.track_clock(state)
        self._track_statustext(state)
        if self.lifecycle.phase is Phase.READY:  # the only phase that reads the ready count
            count, since = self.swarm_view.ready(now, self.lifecycle.wait_swarm)
            tick = Tick(now, self.swarm_unix(), state, count, since)
        else:
            tick = Tick(now, self.swarm_unix(), state)
        actions = self.lifecycle.tick(tick)
        await self._handle(actions)
        if self._exit is not None:
            return
        self.swarm_view.sync_frame()
        now = self.clock.now()
        self.operator_bus.tick(now)
        due = now >= self._next_publish_s - 1e-9
        if due or self.lifecycle.flight_state is not self.swarm_view.published_state:
            # on schedule, and at once when the flight state changes (READY must be heard soon); an
            # unscheduled one never moves the schedule (nor does one with nothing to publish yet)
            self.swarm_view.publish(self.vehicle_state(), self.lifecycle.flight_state)
            if due:
                self._next_publish_s = _next_slot(self._next_publish_s, self.publish_period_s, now)
        if self.lifecycle.setpoint != "none" and now >= self._next_send_s - 1e-9:
            self._send_setpoint(now)

    async def _handle(self, actions: list) -> None:
        for action in actions:
            if isinstance(action, Log):
                self._log(action.fields)
            elif isinstance(action, Command):
                task = asyncio.ensure_future(self._run_command(action))
                self._tasks.add(task)
                task.add_done_callback(self._tasks.discard)
            elif isinstance(action, Step):
                await self._step(action)
            elif isinstance(action, Exit):
                self._exit = action
                self._log(self.stats())
                self._log({"event": "exit", "code": action.code, "reason": action.reason})
        if self.lifecycle.setpoint == "none":
            self.rule.reset()

    def _log(self, fields: dict[str, Any]) -> None:
        if fields.get("event") == "failsafe":
            self.last_failsafe = (str(fields.get("kind", "")), self.clock.now())
        self.emit(fields)
        if self.recorder is not None:
            self.recorder.event({"t_s": self.clock.now(), **fields})

    async def _run_command(self, cmd: Command) -> None:
        error = await execute(self.link, self.cfg, cmd)
        if self._exit is None:
            await self._handle(self.lifecycle.command_done(cmd.id, error, self.clock.now(), self.vehicle_state()))

    # ------------------------------------------------------------------ outputs

    def _send_setpoint(self, now: float) -> Velocity:
        """Send the lifecycle's setpoint now (rule_steps.py) and schedule the next resend."""
        v = self.rule.setpoint(self.lifecycle.setpoint, self.vehicle_state())
        self.link.send_velocity_ned(*v)
        self.last_sent = v
        self.counters["setpoints"] += 1
        self._next_send_s = _next_slot(self._next_send_s, self.resend_period_s, now)
        return v

    async def _step(self, step: Step) -> None:
        # publish first, then let every agent woken at this instant publish too; this publication
        # takes the place of the scheduled one (the schedule restarts from it): never more than
        # one period between two states, and not two states per step where dt_s is the period
        self.swarm_view.publish(self.vehicle_state(), self.lifecycle.flight_state)
        self._next_publish_s = _next_slot(self.clock.now(), self.publish_period_s, self.clock.now())
        for _ in range(3):
            await asyncio.sleep(0)
        self.swarm_view.poll()  # the newest states, right before they are used
        self.swarm_view.verify()  # a lazy secure bus verifies each neighbour's newest state only now
        t0 = time.perf_counter()
        now = self.clock.now()
        state = self.vehicle_state()

        def send() -> Velocity:
            self._next_send_s = now  # the step's setpoint goes out at once; resends follow from it
            return self._send_setpoint(now)

        self.rule.step(step, t0, now, state, self.own_ned(state), self.table, self.swarm_unix, send)

    async def _shutdown(self) -> None:
        for task in list(self._tasks):
            task.cancel()
        for task in list(self._tasks):
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        if self.local_sensor is not None:
            await self.local_sensor.stop()
        with contextlib.suppress(Exception):  # closing must never hide the exit status
            await self.link.close()
        with contextlib.suppress(Exception):
            self.bus.close()
        if self.recorder is not None:
            self.recorder.close()


def _next_slot(previous_s: float, period_s: float, now_s: float) -> float:
    """The next time on a fixed-period schedule; re-anchored at now if it fell behind."""
    nxt = previous_s + period_s
    if nxt <= now_s - 1e-9:
        nxt = now_s + period_s
    return nxt


__all__ = ["AgentRunner", "OperatorAck", "Phase"]
