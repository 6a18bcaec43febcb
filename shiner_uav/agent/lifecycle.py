"""The agent's lifecycle as a sans-IO state machine.

Time, the vehicle's state and the swarm's readiness go in (`tick`), and so do the results of
commands (`command_done`), signals (`signal`) and the operator's commands (`operator`); actions
come out (commands for the link, rule steps, log events, exit). It never touches a socket or a
clock: the runner executes the actions and feeds back their results, and the tests drive it
with made-up states on made-up times.

Phases: connecting -> waiting_healthy -> waiting_go -> taking_control -> arming -> takeoff ->
ready -> swarming -> ending -> landing -> done; plus hold (zero velocity: the operator's hold,
or own position/sensor stale) and failsafe (hands off: a pilot or the autopilot's failsafe
took over, or the autopilot's heartbeat was lost).

The parts: health.py judges the vehicle, hard_limits.py the start, ground.py the phases on the
ground, flight.py the nominal ones in the air, flight_safety.py the checks in the air with the
hold and failsafe phases, operator.py the operator's commands; machine.py holds the state they
share.

`setpoint` tells the runner what to stream: "none" (send nothing), "zero" (zero velocity),
"layer" (hover, vertical towards the altitude layer), "rule" (the last step's velocity).
"""

from __future__ import annotations

from dataclasses import dataclass

from shiner_uav.agent.actions import (  # re-exported: the lifecycle's whole vocabulary in one import
    EXIT_ERROR,
    EXIT_FAILSAFE,
    EXIT_HEARTBEAT,
    EXIT_LIMIT,
    EXIT_OK,
    EXIT_PILOT,
    EXIT_SIGNAL_TWICE,
    EXIT_USAGE,
    OPERATOR_KINDS,
    Action,
    Command,
    Exit,
    Log,
    Phase,
    Step,
    Tick,
)
from shiner_uav.agent.hard_limits import ceiling_problem, layer_warning
from shiner_uav.agent.operator import OperatorCommands
from shiner_uav.link.base import VehicleState

__all__ = [
    "EXIT_ERROR", "EXIT_FAILSAFE", "EXIT_HEARTBEAT", "EXIT_LIMIT", "EXIT_OK", "EXIT_PILOT", "EXIT_SIGNAL_TWICE",
    "EXIT_USAGE", "OPERATOR_KINDS", "Action", "Command", "Exit", "Lifecycle", "Log", "Phase", "Step", "Tick",
]

_GROUND_COMMANDS = ("connect", "take_control", "arm", "takeoff")


@dataclass
class Lifecycle(OperatorCommands):
    """The state machine of one agent; see the module docstring."""

    def start(self, now_s: float) -> list[Action]:
        """Begin: check the ceiling, then connect to the vehicle."""
        self._started_s = self._now_s = now_s
        out: list[Action] = []
        self._enter(Phase.CONNECTING, now_s, out)
        problem = ceiling_problem(self.cfg, self.sysid)
        if problem is not None:
            out.append(Log({"event": "failsafe", "kind": "hard_limit", "action": "refuse", "detail": problem}))
            self._finish(EXIT_LIMIT, f"refused to fly: {problem}", out)
            return out
        warning = layer_warning(self.cfg)
        if warning is not None:
            out.append(Log({"event": "info", "message": f"warning: {warning}"}))
        if self.go_now:
            self._go_s = now_s
            out.append(Log({"event": "info", "message": "--go now: taking off once healthy"}))
        self._command("connect", now_s, out)
        return out

    def next_wake_s(self, now_s: float) -> float | None:
        """Monotonic time of the next due step, if swarming (the runner sleeps until then)."""
        return self._next_step_s if self.phase is Phase.SWARMING else None

    def tick(self, t: Tick) -> list[Action]:
        """Advance on new time / vehicle state; returns the actions to perform now."""
        out: list[Action] = []
        if self.exit is not None:
            return out
        self._vehicle, self._now_s = t.vehicle, t.now_s
        v = t.vehicle
        if v.autopilot is not None:
            self.flavour = v.autopilot
        if v.armed:
            self._armed_seen = True
        self._sensor_watch.update(v)
        if self._air_checks(t, out):
            return out
        getattr(self, f"_tick_{self.phase.value}")(t, out)
        return out

    def command_done(self, command_id: int, error: str | None, now_s: float,
                     vehicle: VehicleState | None = None) -> list[Action]:
        """The runner finished a command: error is None on success, else a one-line reason;
        vehicle: the state at that moment (a refusal's STATUSTEXT often arrives with the ACK)."""
        out: list[Action] = []
        if self._pending is None or self._pending.command.id != command_id or self.exit is not None:
            return out  # a result for a command the machine no longer waits for
        if vehicle is not None:
            self._vehicle = vehicle
        name = self._pending.command.name
        self._pending = None
        if error is None:
            self._retries = 0
            if name in _GROUND_COMMANDS:
                self._ground_success(name, now_s, out)
            elif name == "reconnect":
                self._after_reconnect(now_s, out)
            else:
                self._flight_success(name, now_s, out)
            return out
        self._retries += 1
        if name == "connect":
            self._next_try_s = now_s + self.cfg.timeouts.retry_s
            out.append(Log({"event": "info", "message": f"connect failed (try {self._retries}): {error}"}))
            if now_s - self._started_s > self.cfg.timeouts.connect_s:
                self._finish(EXIT_ERROR, f"cannot connect to the vehicle: {error}", out)
        elif name in ("take_control", "arm", "takeoff"):
            self._ground_failure(name, error, now_s, out)
        elif name in ("request_streams", "reconnect", "disarm"):
            out.append(Log({"event": "info", "message": f"{name} failed: {error}"}))
        else:
            self._flight_failure(name, error, now_s, out)
        return out

    def signal(self, now_s: float, name: str = "SIGTERM") -> list[Action]:
        """SIGINT/SIGTERM: the end action, then exit (a second signal exits at once)."""
        out: list[Action] = []
        if self.exit is not None:
            return out
        self._signalled += 1
        if self._signalled > 1:
            self.setpoint = "none"
            self._finish(EXIT_SIGNAL_TWICE, f"second signal ({name})", out)
            return out
        if self.phase in (Phase.CONNECTING, Phase.WAITING_HEALTHY, Phase.WAITING_GO) or (
            self.phase is Phase.TAKING_CONTROL and not self._armed_seen
        ):
            out.append(Log({"event": "failsafe", "kind": "signal", "action": "exit"}))
            self.setpoint = "none"
            self._finish(EXIT_OK, f"{name} before take-off", out)
            return out
        if self.phase is Phase.FAILSAFE and self._failsafe_kind in ("pilot_mode_change", "autopilot_failsafe"):
            out.append(Log({"event": "failsafe", "kind": "signal", "action": "exit"}))
            self._finish(EXIT_PILOT, f"{name} while the pilot has control", out)
            return out
        if self.phase in (Phase.ENDING, Phase.LANDING, Phase.DONE):
            out.append(Log({"event": "info", "message": f"{name} while ending: already ending"}))
            return out
        action = self.cfg.failsafe.end_action
        out.append(Log({"event": "failsafe", "kind": "signal", "action": action}))
        self._begin_end(action, EXIT_OK, f"{name}: end action {action}", now_s, out)
        return out
