"""The velocity one agent commands: each step of the shiner rule, and the setpoint re-sent between
steps ("zero", "layer": hover towards the altitude layer, "rule": the last step's horizontal).

The vertical always comes from the relative altitude, on a step as on every resend. The noise is
drawn exactly once per step, used or not, so a recorded flight replays draw for draw (record.py).
Sending is the caller's: `step` gets a `send` that puts the setpoint out and returns it.
"""

from __future__ import annotations

import math
import time
from typing import Callable

import numpy as np

from shiner_uav.agent.actions import Emit, Step
from shiner_uav.agent.config import AgentConfig
from shiner_uav.agent.controller import BrightnessMap, Fence, layer_vertical_mps, step_setpoint
from shiner_uav.agent.record import FlightRecorder, step_entry
from shiner_uav.bus.neighbours import NeighbourTable
from shiner_uav.core.randomness import agent_rng
from shiner_uav.core.rule import draw_noise
from shiner_uav.link.base import VehicleState

Velocity = tuple[float, float, float]


class RuleSteps:
    """The rule's state on agent `sysid` (seeded noise, the last step's velocity) and its steps.

    `target_alt_m`: the vehicle's altitude layer above home; `late_s`: a step later than this is
    a deadline miss; `counters`: the runner's, where "steps" and "deadline_misses" are counted;
    `emit`: the step events; `log`: the no_neighbours failsafe."""

    def __init__(self, cfg: AgentConfig, sysid: int, seed: int, target_alt_m: float, late_s: float,
                 counters: dict[str, int], emit: Emit, log: Emit, recorder: FlightRecorder | None = None,
                 steps: int | None = None) -> None:
        self.cfg = cfg
        self.params = cfg.rule.params()
        self.dt_s = cfg.rule.dt_s
        self.brightness_of = BrightnessMap(cfg.sensor)
        self.fence = Fence(cfg.fence)
        self.rng = agent_rng(seed, sysid)
        self.target_alt_m = target_alt_m
        self.late_s = late_s
        self.counters = counters
        self.emit = emit
        self.log = log
        self.recorder = recorder
        self.steps = steps
        self.rule_v_ne = np.zeros(2)  # m/s, the last step's horizontal velocity
        self._had_neighbours: bool | None = None

    def reset(self) -> None:
        """Forget the last step's velocity (the lifecycle stopped streaming)."""
        self.rule_v_ne = np.zeros(2)

    def _vertical(self, state: VehicleState) -> float:
        if not math.isfinite(state.relative_alt_m):
            return 0.0
        return layer_vertical_mps(-state.relative_alt_m, -self.target_alt_m, self.cfg.limits)

    def setpoint(self, mode: str, state: VehicleState) -> Velocity:
        """The NED velocity (m/s) to send for the lifecycle's setpoint `mode` ("zero" | "layer" | "rule")."""
        if mode == "zero":
            return (0.0, 0.0, 0.0)
        if mode == "layer":
            return (0.0, 0.0, self._vertical(state))
        return (float(self.rule_v_ne[0]), float(self.rule_v_ne[1]), self._vertical(state))

    def step(self, step: Step, t0: float, now_s: float, state: VehicleState,
             own: tuple[float, float, float] | None, table: NeighbourTable, swarm_unix: Callable[[], float],
             send: Callable[[], Velocity | None]) -> None:
        """Step `step` at monotonic now_s on `state` (read at perf_counter t0), own position in the
        swarm frame and the table's fresh neighbours: decide, `send`, then log and record."""
        noise = draw_noise(self.rng, 1)  # exactly once per step, used or not
        if own is None or state.sensor_value is None:  # the lifecycle holds before this can happen
            self.rule_v_ne = np.zeros(2)
            return
        brightness = self.brightness_of(state.sensor_value)
        fresh = table.fresh(now_s)
        others = np.array([(n.north_m, n.east_m) for n in fresh], dtype=float).reshape(-1, 2)
        result = step_setpoint(own, brightness, others, self.params, noise, self.dt_s, self.rule_v_ne,
                               -self.target_alt_m, self.cfg.limits, self.fence)
        # the vertical of the step is computed from relative altitude, as on every resend
        self.rule_v_ne = np.array(result.velocity_ned_mps[:2])
        compute_s = time.perf_counter() - t0  # state in -> setpoint decided (the send is I/O)
        sent = send()
        lateness_s = now_s - step.scheduled_s
        miss = lateness_s > self.late_s
        used = [n for n, u in zip(fresh, result.used_mask) if u]
        ages = [round(n.age_s, 4) for n in used]
        self.counters["steps"] += 1
        self.counters["deadline_misses"] += int(miss)
        has = bool(used)
        if not has and self._had_neighbours is not False:
            self.log({"event": "failsafe", "kind": "no_neighbours", "action": "environment_only"})
        self._had_neighbours = has
        self.emit({"event": "step", "k": step.k, "steps": self.steps, "north_m": round(own[0], 3),
                   "east_m": round(own[1], 3), "brightness": brightness, "neighbours": len(used),
                   "neighbour_age_s": ages, "compute_s": compute_s, "deadline_miss": miss})
        if self.recorder is not None:
            self.recorder.step(step_entry(step.k, now_s, swarm_unix(), own, state, brightness, fresh, result, noise,
                                          sent, compute_s, miss))
