"""The agent's asyncio loop: wires link + bus + clock + lifecycle + controller.

Every tick (1 / setpoint.resend_hz, and at each due step) it reads the vehicle state,
advances the lifecycle, executes its actions (link commands as tasks, rule steps),
re-sends the current setpoint (so GUID_TIMEOUT / COM_OF_LOSS_T never fire while
healthy; nothing is sent while the lifecycle says "none") and publishes its own state
on the bus at publish_rate_hz (and right before each step, so a swarm stepping together
uses each other's positions at the step time; the schedule restarts from that one, so a
state goes out at least once a period and not twice a step). The bus is polled at each
tick and right before each step (`bus.poll`, where the bus has one): received states are
handled in the tick's wake-up, and the step uses the newest. A secure bus opened with
`lazy_states` holds states unverified until `bus.verify_pending()`: the runner calls it
before each step, and at every tick outside swarming (the ready count, the status), so a
swarming drone checks the signature of each neighbour's newest state once per step, not
of every state heard (secure_bus.py); with steps longer than half the staleness it also
does so every half staleness, so the table stays fresh between steps. Staleness is still
judged on the receipt time. Its states and its neighbour table carry
the frame id of its reference point (`wire.frame_id_of`): a neighbour flying around another
reference point is refused rather than mixed in.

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
import math
import time
from typing import Any, Callable

import numpy as np

from shiner_uav.agent.clocks import ClockOffset
from shiner_uav.agent.operator_bus import OperatorBus
from shiner_uav.agent.config import AgentConfig
from shiner_uav.agent.controller import BrightnessMap, Fence, layer_vertical_mps, own_ned_m, step_setpoint
from shiner_uav.agent.link_commands import execute
from shiner_uav.agent.lifecycle import Command, Exit, Lifecycle, Log, Phase, Step, Tick
from shiner_uav.agent.readiness import ReadyTimes
from shiner_uav.agent.record import FlightRecorder, step_entry
from shiner_uav.agent.status import OperatorAck, status_snapshot
from shiner_uav.agent.sensor import LocalSensor
from shiner_uav.bus.base import Bus, BusError
from shiner_uav.bus.neighbours import NeighbourTable
from shiner_uav.bus.wire import WIRE_VERSION, FlightState, StateMessage, encode_state, frame_id_of, sysid_from_key
from shiner_uav.clock import Clock
from shiner_uav.core.geodesy import GeoPoint
from shiner_uav.core.randomness import agent_rng
from shiner_uav.core.rule import draw_noise
from shiner_uav.link.base import VehicleLink, VehicleState

Emit = Callable[[dict[str, Any]], None]
_READY_STATES = frozenset({FlightState.READY, FlightState.SWARMING})
_CLOCK_OFFSET_LOG_S = 1.0  # a companion clock further off GPS time than this is logged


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
        self.params = cfg.rule.params()
        self.dt_s = cfg.rule.dt_s
        self.brightness_of = BrightnessMap(cfg.sensor)
        self.fence = Fence(cfg.fence)
        self.rng = agent_rng(seed, sysid)
        self.table = NeighbourTable(sysid, cfg.bus.staleness_s)
        if steps is None and duration_s is None:
            duration_s = cfg.run.duration_s  # the configured default run length
        self.lifecycle = Lifecycle(cfg, sysid, steps=steps, duration_s=duration_s, no_arm=no_arm,
                                   wait_swarm=wait_swarm, go_now=go_now)
        self.clock_offset = ClockOffset()
        self._offset_logged = False
        self._statustext_s: float | None = None
        self._frame_ref: GeoPoint | None = None
        self.frame_id = 0
        self.started_s = clock.now()
        self.last_failsafe: tuple[str, float | None] = ("", None)
        self.ready_times = ReadyTimes(sysid)
        self._published_state: FlightState | None = None
        self.steps = steps
        self.resend_period_s = 1.0 / cfg.setpoint.resend_hz
        self.publish_period_s = 1.0 / cfg.bus.publish_rate_hz
        self.counters: dict[str, int] = {"setpoints": 0, "published": 0, "publish_errors": 0, "steps": 0,
                                         "deadline_misses": 0}
        self.rule_v_ne = np.zeros(2)
        self.last_sent: tuple[float, float, float] | None = None
        self._seq = 0
        self._next_send_s = 0.0
        self._next_publish_s = 0.0
        self._tasks: set[asyncio.Task] = set()
        self._signals: list[str] = []
        self._had_neighbours: bool | None = None
        self._exit: Exit | None = None
        self._sync_frame()
        self._poll_bus: Callable[[], None] = getattr(bus, "poll", None) or (lambda: None)
        self._verify_pending: Callable[[], int] = getattr(bus, "verify_pending", None) or (lambda: 0)
        self._delivery_delay_s: Callable[[], float] = lambda: getattr(bus, "delivery_delay_s", 0.0)
        self._verified_s = -math.inf  # when the bus last verified its pending states
        bus.subscribe(self._on_payload)
        self.operator_bus = OperatorBus(self, swarm or bus.swarm, require_authenticated=require_authenticated)  # type: ignore[attr-defined]

    # ------------------------------------------------------------------ inputs

    def _on_payload(self, key: str, payload: bytes) -> None:
        self._sync_frame()
        delay = self._delivery_delay_s()  # a state verified when used was received that long ago
        now = self.clock.now() - delay
        if self.table.offer(key, payload, now, self.swarm_unix() - delay):
            sysid = sysid_from_key(key)
            latest = self.table.latest(sysid)
            if latest is not None:
                self.ready_times.note(sysid, latest[0].flight_state in _READY_STATES, now)

    @property
    def ref(self) -> GeoPoint | None:
        """The swarm frame's reference point (config, the operator's go, or own home)."""
        return self.lifecycle.reference

    def _sync_frame(self) -> None:
        """The frame id of the current reference point (0 while there is none) on the table."""
        ref = self.ref
        if ref is not self._frame_ref:
            self._frame_ref = ref
            self.frame_id = 0 if ref is None else frame_id_of(ref.lat_deg, ref.lon_deg, ref.alt_m)
            self.table.frame_id = self.frame_id

    def swarm_unix(self) -> float:
        """Unix time of the swarm: the companion's clock corrected to the autopilot's GPS time."""
        return self.clock_offset.swarm_unix(self.unix_time())

    def _track_clock(self, state: VehicleState) -> None:
        """Feed each new SYSTEM_TIME to the offset estimate; log a large offset once."""
        if not self.clock_offset.offer_report(state.system_time_unix_s, state.system_time_rx_s, self.unix_time(),
                                              self.clock.now()):
            return
        offset = self.clock_offset.offset_s
        if offset is not None and abs(offset) > _CLOCK_OFFSET_LOG_S and not self._offset_logged:
            self._offset_logged = True
            self._log({"event": "info", "message": f"the companion clock is {-offset:+.1f} s off the autopilot's "
                       "GPS time: bus stamps and the step grid use GPS time", "clock_offset_s": offset})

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
            self.recorder.header(sysid=self.sysid, seed=self.seed, params=self.params, dt_s=self.dt_s,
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
        self._poll_bus()  # what arrived since the last tick, in this wake-up (ZenohBus.poll)
        if self.lifecycle.phase is not Phase.SWARMING or \
                self.clock.now() - self._verified_s >= self.cfg.bus.staleness_s / 2:
            # swarming, states are verified when a step uses them (and at least every half
            # staleness, so the table, the status and `swarm status` stay fresh between long steps)
            self._verify_states()
        while self._signals and self._exit is None:
            await self._handle(self.lifecycle.signal(self.clock.now(), self._signals.pop(0)))
        now = self.clock.now()
        state = self.vehicle_state()
        self._track_clock(state)
        self._track_statustext(state)
        if self.lifecycle.phase is Phase.READY:  # the only phase that reads the ready count
            ready_ids = [n.sysid for n in self.table.fresh(now) if n.flight_state in _READY_STATES]
            since = self.ready_times.since_s(ready_ids, self.lifecycle.wait_swarm)
            tick = Tick(now, self.swarm_unix(), state, 1 + len(ready_ids), since)
        else:
            tick = Tick(now, self.swarm_unix(), state)
        actions = self.lifecycle.tick(tick)
        await self._handle(actions)
        if self._exit is not None:
            return
        self._sync_frame()
        now = self.clock.now()
        self.operator_bus.tick(now)
        due = now >= self._next_publish_s - 1e-9
        if due or self.lifecycle.flight_state is not self._published_state:
            # on schedule, and at once when the flight state changes (READY must be heard soon); an
            # unscheduled one never moves the schedule (nor does one with nothing to publish yet)
            self._publish(self.vehicle_state())
            if due:
                self._next_publish_s = _next_slot(self._next_publish_s, self.publish_period_s, now)
        if self.lifecycle.setpoint != "none" and now >= self._next_send_s - 1e-9:
            self._send_setpoint(now)

    def _verify_states(self) -> None:
        self._verified_s = self.clock.now()
        self._verify_pending()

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
            self.rule_v_ne = np.zeros(2)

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

    def own_ned(self, state: VehicleState) -> tuple[float, float, float] | None:
        ref = self.ref
        if ref is None or not all(map(math.isfinite, (state.lat_deg, state.lon_deg, state.alt_amsl_m))):
            return None
        if abs(state.lat_deg) < 1e-7 and abs(state.lon_deg) < 1e-7:
            return None  # lat = lon = 0: the autopilot has no position yet
        return own_ned_m(state.lat_deg, state.lon_deg, state.alt_amsl_m, ref)

    def _vertical(self, state: VehicleState) -> float:
        if not math.isfinite(state.relative_alt_m):
            return 0.0
        return layer_vertical_mps(-state.relative_alt_m, -self.lifecycle.target_alt_m, self.cfg.limits)

    def _send_setpoint(self, now: float) -> None:
        mode = self.lifecycle.setpoint
        state = self.vehicle_state()
        if mode == "zero":
            v = (0.0, 0.0, 0.0)
        elif mode == "layer":
            v = (0.0, 0.0, self._vertical(state))
        else:
            v = (float(self.rule_v_ne[0]), float(self.rule_v_ne[1]), self._vertical(state))
        self.link.send_velocity_ned(*v)
        self.last_sent = v
        self.counters["setpoints"] += 1
        self._next_send_s = _next_slot(self._next_send_s, self.resend_period_s, now)

    def _publish(self, state: VehicleState) -> None:
        own = self.own_ned(state)
        if own is None:
            return
        sensor = state.sensor_value if state.sensor_value is not None and math.isfinite(state.sensor_value) else None
        self._sync_frame()
        msg = StateMessage(WIRE_VERSION, self.sysid, self._seq, self.swarm_unix(), own[0], own[1], own[2],
                           state.vn_mps, state.ve_mps, state.vd_mps, sensor, self.lifecycle.flight_state,
                           self.frame_id)
        try:
            self.bus.set_position(own[0], own[1])  # the cell to publish in and listen around (no-op all-to-all)
            self.bus.publish(encode_state(msg))
            self.ready_times.note(self.sysid, msg.flight_state in _READY_STATES, self.clock.now())
            self._published_state = msg.flight_state
            self._seq += 1
            self.counters["published"] += 1
        except BusError:
            self.counters["publish_errors"] += 1

    async def _step(self, step: Step) -> None:
        # publish first, then let every agent woken at this instant publish too; this publication
        # takes the place of the scheduled one (the schedule restarts from it): never more than
        # one period between two states, and not two states per step where dt_s is the period
        self._publish(self.vehicle_state())
        self._next_publish_s = _next_slot(self.clock.now(), self.publish_period_s, self.clock.now())
        for _ in range(3):
            await asyncio.sleep(0)
        self._poll_bus()  # the newest states, right before they are used
        self._verify_states()  # a lazy secure bus verifies each neighbour's newest state only now
        t0 = time.perf_counter()
        now = self.clock.now()
        state = self.vehicle_state()
        own = self.own_ned(state)
        noise = draw_noise(self.rng, 1)  # exactly once per step, used or not
        if own is None or state.sensor_value is None:  # the lifecycle holds before this can happen
            self.rule_v_ne = np.zeros(2)
            return
        brightness = self.brightness_of(state.sensor_value)
        fresh = self.table.fresh(now)
        others = np.array([(n.north_m, n.east_m) for n in fresh], dtype=float).reshape(-1, 2)
        result = step_setpoint(own, brightness, others, self.params, noise, self.dt_s, self.rule_v_ne,
                               -self.lifecycle.target_alt_m, self.cfg.limits, self.fence)
        # the vertical of the step is computed from relative altitude, as on every resend
        self.rule_v_ne = np.array(result.velocity_ned_mps[:2])
        compute_s = time.perf_counter() - t0  # state in -> setpoint decided (the send is I/O)
        self._next_send_s = now
        self._send_setpoint(now)
        lateness_s = now - step.scheduled_s
        miss = lateness_s > self.resend_period_s
        used = [n for n, u in zip(fresh, result.used_mask) if u]
        ages = [round(n.age_s, 4) for n in used]
        self.counters["steps"] += 1
        self.counters["deadline_misses"] += int(miss)
        has = bool(used)
        if not has and self._had_neighbours is not False:
            self._log({"event": "failsafe", "kind": "no_neighbours", "action": "environment_only"})
        self._had_neighbours = has
        self.emit({"event": "step", "k": step.k, "steps": self.steps, "north_m": round(own[0], 3),
                   "east_m": round(own[1], 3), "brightness": brightness, "neighbours": len(used),
                   "neighbour_age_s": ages, "compute_s": compute_s, "deadline_miss": miss})
        if self.recorder is not None:
            self.recorder.step(step_entry(step.k, now, self.swarm_unix(), own, state, brightness, fresh, result, noise,
                                          self.last_sent, compute_s, miss))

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
