"""The nominal flight phases: takeoff, ready, swarming, ending, landing, done.

Steps are scheduled on the monotonic clock: step grid point 0 is the first multiple of dt of the
swarm time (GPS time from the autopilot, else the companion's unix clock) after the swarm
starts, converted to monotonic time once; from then on a step of the unix clock (NTP, a Pi
without RTC) changes nothing. A hold keeps the grid, so a swarm that resumes steps together.
The checks in the air, the hold and failsafe phases and the way back are in flight_safety.py.
"""

from __future__ import annotations

import math

from shiner_uav.agent.actions import EXIT_ERROR, EXIT_FAILSAFE, EXIT_OK, Action, Log, Phase, Step, Tick
from shiner_uav.agent.ground import GroundPhases
from shiner_uav.agent.health import climbing

_MAX_RETRIES = 3  # of a refused mode change at the end
START_MARGIN_S = 0.5  # > the publish period plus latency: every agent has heard the last READY by then


class FlightPhases(GroundPhases):
    """Ticks of the nominal phases in the air and the results of their commands."""

    # ------------------------------------------------------------------ phases
    def _tick_takeoff(self, t: Tick, out: list[Action]) -> None:
        v = t.vehicle
        if self._disarmed_before_takeoff(t, out):
            return
        if math.isfinite(v.relative_alt_m) and v.relative_alt_m >= self.target_alt_m - self.cfg.layer.tolerance_m:
            self._enter(Phase.READY, t.now_s, out)
            self.setpoint = "layer"
            return
        if t.now_s - self._since_s > self.cfg.timeouts.takeoff_s:
            out.append(Log({"event": "failsafe", "kind": "takeoff_timeout", "action": "land"}))
            self._begin_end("land", EXIT_FAILSAFE, "take-off did not reach the layer in time", t.now_s, out)
            return
        if self.setpoint == "none" and self._pending is None and not self._takeoff_sent:
            if climbing(v):
                # A take-off whose ACK was lost is answered FAILED on the retry, because the
                # vehicle is already climbing: it was accepted.
                self._takeoff_sent = True
                self._retries = 0
                out.append(Log({"event": "info", "message": "take-off under way: a refused retry is ignored"}))
            elif t.now_s >= self._next_try_s:
                self._command("takeoff", t.now_s, out, self.target_alt_m)

    def _tick_ready(self, t: Tick, out: list[Action]) -> None:
        self.setpoint = "layer"
        v = t.vehicle
        if not (math.isfinite(v.relative_alt_m)
                and abs(v.relative_alt_m - self.target_alt_m) <= 2 * self.cfg.layer.tolerance_m):
            return
        first = not self._wait_done and self.wait_swarm > 1
        if self._wait_done or (t.ready_count >= self.wait_swarm and (not first or t.ready_since_s is not None)):
            self._wait_done = True
            self.waiting_for = []
            self._start_swarm(t, out, t.ready_since_s if first else None)
        elif t.now_s - self._since_s > self.cfg.timeouts.wait_swarm_s:
            out.append(Log({"event": "info", "message": f"wait-swarm timeout: {t.ready_count}/"
                            f"{self.wait_swarm} ready after {self.cfg.timeouts.wait_swarm_s:g} s; starting"}))
            self._wait_done = True
            self.waiting_for = []
            self._start_swarm(t, out)
        else:
            self.waiting_for = [f"neighbours ready ({t.ready_count}/{self.wait_swarm})"]
            self._throttled_log(t.now_s, out, {"event": "waiting", "phase": self.phase.value,
                                               "for": self.waiting_for})

    def _next_grid_s(self, now_s: float) -> float:
        """The first step grid point at or after now (monotonic)."""
        assert self._grid_origin_s is not None
        dt = self.cfg.rule.dt_s
        k = math.floor((now_s - self._grid_origin_s) / dt + 1.0 - 1e-9)
        return self._grid_origin_s + k * dt

    def _start_swarm(self, t: Tick, out: list[Action], ready_since_s: float | None = None) -> None:
        """Begin stepping at the next grid point; after a wait for the swarm, at the first grid
        point START_MARGIN_S after the last vehicle published READY, which every agent heard at
        (nearly) the same time, so that they all take their first step together."""
        if self._grid_origin_s is None:
            # grid point 0: the next multiple of dt of the swarm time, as a monotonic time (once)
            dt = self.cfg.rule.dt_s
            first_unix = math.floor(t.unix_s / dt + 1.0 - 1e-9) * dt
            self._grid_origin_s = t.now_s + (first_unix - t.unix_s)
        not_before = t.now_s if ready_since_s is None else max(t.now_s, ready_since_s + START_MARGIN_S)
        self._next_step_s = self._next_grid_s(not_before)
        self._swarm_started_s = t.now_s
        self._enter(Phase.SWARMING, t.now_s, out)
        self.setpoint = "layer"  # until the first step

    def _swarm_over(self, now_s: float) -> bool:
        elapsed = self._swarm_elapsed_s + (now_s - self._swarm_started_s if self._swarm_started_s is not None else 0)
        if self.duration_s is not None and elapsed >= self.duration_s:
            return True
        return self.steps is not None and self.steps_done >= self.steps

    def _tick_swarming(self, t: Tick, out: list[Action]) -> None:
        assert self._next_step_s is not None
        if t.now_s < self._next_step_s - 1e-6:
            return
        if self._swarm_over(t.now_s):
            self._begin_end(self.cfg.failsafe.end_action, EXIT_OK, "run complete", t.now_s, out)
            return
        out.append(Step(self.steps_done, self._next_step_s))
        self.setpoint = "rule"
        self.steps_done += 1
        self._next_step_s += self.cfg.rule.dt_s
        if self._next_step_s < t.now_s - 1e-6:  # fell behind (a stall): skip, never burst
            self._next_step_s = self._next_grid_s(t.now_s)

    def _tick_ending(self, t: Tick, out: list[Action]) -> None:
        self.setpoint = "zero"
        v = t.vehicle
        if not v.armed and v.in_air is not True:
            self.setpoint = "none"  # on the ground and disarmed already: nothing to land
            self._enter(Phase.DONE, t.now_s, out)
            self._finish(self._exit_code_after_landing, self._end_reason or "landed", out)
            return
        if self._pending is None and t.now_s >= self._next_try_s:
            self._command("set_mode", t.now_s, out, self._end_mode)

    def _tick_landing(self, t: Tick, out: list[Action]) -> None:
        v = t.vehicle
        self.setpoint = "none"
        if not v.armed:
            self._enter(Phase.DONE, t.now_s, out)
            self._finish(self._exit_code_after_landing, self._end_reason or "landed", out)
            return
        if v.in_air is False:
            if self._landed_since_s is None:
                self._landed_since_s = t.now_s
            elif t.now_s - self._landed_since_s > 3.0 and self._pending is None and not self._ground_disarm_sent:
                self._ground_disarm_sent = True
                self._command("disarm", t.now_s, out)
        else:
            self._landed_since_s = None
        if t.now_s - self._since_s > self.cfg.timeouts.landing_s:
            self._finish(EXIT_ERROR, f"not landed and disarmed after {self.cfg.timeouts.landing_s:g} s", out)

    def _tick_done(self, t: Tick, out: list[Action]) -> None:
        pass

    # ------------------------------------------------------------------ command results
    def _flight_success(self, name: str, now_s: float, out: list[Action]) -> None:
        if name == "set_mode" and self.phase is Phase.ENDING:
            self.setpoint = "none"
            if self._end_mode == "LOITER":
                self._enter(Phase.DONE, now_s, out)
                self._finish(self._exit_code_after_landing, self._end_reason, out)
            else:
                self._enter(Phase.LANDING, now_s, out)
    def _flight_failure(self, name: str, error: str, now_s: float, out: list[Action]) -> None:
        self._next_try_s = now_s + self.cfg.timeouts.retry_s
        out.append(Log({"event": "info", "message": f"{name} failed (try {self._retries}): {error}{self._says()}"}))
        if name != "set_mode" or self._retries < _MAX_RETRIES:
            return  # the phase's tick retries after retry_s
        if self._end_mode != "LAND":
            out.append(Log({"event": "info", "message": f"{self._end_mode} refused: landing instead"}))
            self._end_mode = "LAND"
            self._retries = 0
        else:
            self._finish(EXIT_ERROR, f"cannot switch to LAND: {error}", out)
