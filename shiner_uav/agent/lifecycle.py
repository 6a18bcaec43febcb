"""The agent's lifecycle as a sans-IO state machine.

Time, the vehicle's state and the swarm's readiness go in (`tick`, `command_done`,
`signal`); actions come out (commands for the link, rule steps, log events, exit).
It never touches a socket or a clock: the runner executes the actions and feeds back
their results, and the tests drive it with made-up states on made-up times.

Phases: connecting -> waiting_healthy -> taking_control -> arming -> takeoff -> ready
-> swarming -> ending -> landing -> done; plus hold (zero velocity while own data is
stale) and failsafe (hands off: pilot took over, or autopilot heartbeat lost).

`setpoint` tells the runner what to stream: "none" (send nothing), "zero" (zero
velocity), "layer" (hover, vertical towards the altitude layer), "rule" (the last
step's velocity).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from shiner_uav.agent.config import AgentConfig
from shiner_uav.bus.wire import FlightState
from shiner_uav.link.base import VehicleState
from shiner_uav.link.modes import PX4, control_mode, modes_match


class Phase(str, Enum):
    CONNECTING = "connecting"
    WAITING_HEALTHY = "waiting_healthy"
    TAKING_CONTROL = "taking_control"
    ARMING = "arming"
    TAKEOFF = "takeoff"
    READY = "ready"
    SWARMING = "swarming"
    ENDING = "ending"
    LANDING = "landing"
    DONE = "done"
    HOLD = "hold"
    FAILSAFE = "failsafe"


# Exit statuses of the agent process.
EXIT_OK = 0
EXIT_ERROR = 1  # could not connect / get healthy / take control / arm / land
EXIT_PILOT = 3  # a pilot (someone else) took over
EXIT_FAILSAFE = 4  # a failsafe ended the flight (stale data, battery, takeoff timeout)
EXIT_HEARTBEAT = 5  # the autopilot stayed silent
EXIT_SIGNAL_TWICE = 130


@dataclass(frozen=True)
class Command:
    """Run `name` on the link (connect, reconnect, take_control, arm, takeoff, set_mode, disarm)."""

    id: int
    name: str
    arg: object = None


@dataclass(frozen=True)
class Step:
    """Compute and send rule step `k` (0-based) now; `scheduled_s` is when it was due."""

    k: int
    scheduled_s: float


@dataclass(frozen=True)
class Log:
    """A log event: {"event": "phase"|"failsafe"|"info", ...}."""

    fields: dict


@dataclass(frozen=True)
class Exit:
    code: int
    reason: str


Action = Command | Step | Log | Exit


@dataclass(frozen=True)
class Tick:
    """What the runner knows now: monotonic and unix time, the vehicle, the swarm."""

    now_s: float
    unix_s: float
    vehicle: VehicleState
    ready_count: int = 1  # vehicles (self included) ready or swarming, fresh on the bus


_CLIMB_SIGN_M = 0.5  # above home: off the ground, so a take-off was accepted


def _climbing(v: VehicleState) -> bool:
    """The vehicle is airborne and above the ground after a take-off command."""
    return bool(v.armed and v.in_air and math.isfinite(v.relative_alt_m) and v.relative_alt_m > _CLIMB_SIGN_M)


_AIR_PHASES = {"takeoff", "ready", "swarming", "hold"}
_FLIGHT_STATE = {
    Phase.CONNECTING: FlightState.GROUND, Phase.WAITING_HEALTHY: FlightState.GROUND,
    Phase.TAKING_CONTROL: FlightState.GROUND, Phase.ARMING: FlightState.GROUND,
    Phase.TAKEOFF: FlightState.TAKEOFF, Phase.READY: FlightState.READY,
    Phase.SWARMING: FlightState.SWARMING, Phase.ENDING: FlightState.LANDING,
    Phase.LANDING: FlightState.LANDING, Phase.DONE: FlightState.LANDED,
    Phase.HOLD: FlightState.HOLD, Phase.FAILSAFE: FlightState.FAILSAFE,
}
_END_MODES = {"land": "LAND", "rtl": "RTL", "hold": "LOITER"}
_MAX_RETRIES = 3


@dataclass
class _Pending:
    command: Command
    sent_s: float


@dataclass
class Lifecycle:
    """The state machine of one agent; see the module docstring."""

    cfg: AgentConfig
    sysid: int
    steps: int | None = None  # stop after this many steps ...
    duration_s: float | None = None  # ... or after this long swarming
    no_arm: bool = False  # attach to a vehicle already flying in GUIDED/OFFBOARD
    wait_swarm: int = 1  # vehicles (self included) that must be ready before stepping

    phase: Phase = Phase.CONNECTING
    setpoint: str = "none"
    steps_done: int = 0
    exit: Exit | None = None
    in_control: bool = False
    flavour: str | None = None
    _next_id: int = 0
    _pending: _Pending | None = None
    _since_s: float = 0.0
    _started_s: float = 0.0
    _retries: int = 0
    _next_try_s: float = 0.0
    _resume: Phase | None = None
    _failsafe_kind: str = ""
    _exit_code_after_landing: int = EXIT_OK
    _end_reason: str = ""
    _end_mode: str = "LAND"
    _swarm_started_s: float | None = None
    _swarm_elapsed_s: float = 0.0
    _next_step_unix: float | None = None
    _wait_done: bool = False
    _landed_since_s: float | None = None
    _signalled: int = 0
    _battery_tripped: bool = False
    _last_unix_offset: float = 0.0
    _ground_disarm_sent: bool = False
    _armed_seen: bool = False
    _takeoff_sent: bool = False

    # ------------------------------------------------------------------ public API

    @property
    def flight_state(self) -> FlightState:
        """What to publish on the bus."""
        return _FLIGHT_STATE[self.phase]

    @property
    def target_alt_m(self) -> float:
        """This vehicle's altitude layer, metres above home."""
        return self.cfg.layer.altitude_m(self.sysid)

    def start(self, now_s: float) -> list[Action]:
        """Begin: connect to the vehicle."""
        self._started_s = now_s
        out: list[Action] = []
        self._enter(Phase.CONNECTING, now_s, out)
        self._command("connect", now_s, out)
        return out

    def next_wake_s(self, now_s: float) -> float | None:
        """Monotonic time of the next due step, if swarming (the runner sleeps until then)."""
        if self.phase is Phase.SWARMING and self._next_step_unix is not None:
            return now_s + (self._next_step_unix - (now_s + self._last_unix_offset))
        return None

    def command_done(self, command_id: int, error: str | None, now_s: float) -> list[Action]:
        """The runner finished a command: error is None on success, else a one-line reason."""
        out: list[Action] = []
        if self._pending is None or self._pending.command.id != command_id or self.exit is not None:
            return out  # a result for a command the machine no longer waits for
        name = self._pending.command.name
        self._pending = None
        if error is None:
            self._retries = 0
            self._on_success(name, now_s, out)
        else:
            self._on_failure(name, error, now_s, out)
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
        if self.phase in (Phase.CONNECTING, Phase.WAITING_HEALTHY) or (
            self.phase is Phase.TAKING_CONTROL and not self._armed_seen
        ):
            out.append(Log({"event": "failsafe", "kind": "signal", "action": "exit"}))
            self.setpoint = "none"
            self._finish(EXIT_OK, f"{name} before take-off", out)
            return out
        if self.phase is Phase.FAILSAFE and self._failsafe_kind == "pilot_mode_change":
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

    def tick(self, t: Tick) -> list[Action]:
        """Advance on new time / vehicle state; returns the actions to perform now."""
        out: list[Action] = []
        if self.exit is not None:
            return out
        self._last_unix_offset = t.unix_s - t.now_s
        v = t.vehicle
        if v.autopilot is not None:
            self.flavour = v.autopilot
        if v.armed:
            self._armed_seen = True
        if self._checks(t, out):
            return out
        handler = getattr(self, f"_tick_{self.phase.value}")
        handler(t, out)
        return out

    # ------------------------------------------------------------------ checks

    def _hb_fresh(self, t: Tick) -> bool:
        hb = t.vehicle.heartbeat_time_s
        return hb is not None and t.now_s - hb <= self.cfg.timeouts.heartbeat_lost_s

    def _position_fresh(self, t: Tick) -> bool:
        p = t.vehicle.position_time_s
        return (p is not None and t.now_s - p <= self.cfg.timeouts.position_stale_s
                and all(map(math.isfinite, (t.vehicle.lat_deg, t.vehicle.lon_deg, t.vehicle.alt_amsl_m))))

    def _sensor_fresh(self, t: Tick) -> bool:
        s = t.vehicle.sensor_time_s
        return (s is not None and t.vehicle.sensor_value is not None
                and math.isfinite(t.vehicle.sensor_value) and t.now_s - s <= self.cfg.timeouts.sensor_stale_s)

    def _expected_modes(self) -> tuple[str, ...]:
        if self.phase in (Phase.LANDING,):
            return (self._end_mode, "LAND") if self._end_mode == "RTL" else (self._end_mode,)
        return (control_mode(self.flavour),)

    def _checks(self, t: Tick, out: list[Action]) -> bool:
        """Failsafes common to the phases in the air; True if one fired (tick handled)."""
        v = t.vehicle
        phase = self.phase
        monitored = phase.value in _AIR_PHASES or phase in (Phase.ENDING, Phase.LANDING) or (
            phase is Phase.ARMING and self.in_control)
        if not monitored or not self.in_control:
            return False
        # autopilot heartbeat lost: hands off, wait for it to come back
        if not self._hb_fresh(t):
            self._failsafe("heartbeat_lost", "stop_and_reconnect", t.now_s, out)
            return True
        if self._pending is not None and self._pending.command.name in ("set_mode", "take_control"):
            return False  # our own mode change is under way
        # someone else changed the mode (or disarmed): never fight it
        mode_ok = any(modes_match(self.flavour, m, v.mode) for m in self._expected_modes())
        armed_lost = self._armed_seen and not v.armed and phase not in (Phase.ARMING, Phase.LANDING, Phase.ENDING)
        if not mode_ok or armed_lost:
            what = f"mode {v.mode}" if not mode_ok else "disarmed"
            action = self.cfg.failsafe.pilot_mode_change
            self._failsafe("pilot_mode_change", action, t.now_s, out, detail=what)
            if action == "exit":
                self._finish(EXIT_PILOT, f"pilot took control ({what})", out)
            return True
        if phase.value not in _AIR_PHASES:
            return False
        # battery low: the configured action, once
        pct = v.battery_remaining_pct
        if pct is not None and pct < self.cfg.failsafe.battery_low_pct and not self._battery_tripped:
            self._battery_tripped = True
            action = self.cfg.failsafe.battery_low
            out.append(Log({"event": "failsafe", "kind": "battery_low", "action": action,
                            "battery_pct": pct}))
            self._begin_end(action, EXIT_FAILSAFE, f"battery low ({pct:.0f}%)", t.now_s, out)
            return True
        # own position or sensor stale: hold, then land
        if phase in (Phase.READY, Phase.SWARMING, Phase.TAKEOFF) and (
            phase is not Phase.TAKEOFF or self.flavour == PX4
        ):
            stale = None
            if not self._position_fresh(t):
                stale = "position_stale"
            elif phase is not Phase.TAKEOFF and not self._sensor_fresh(t):
                stale = "sensor_stale"
            if stale is not None:
                out.append(Log({"event": "failsafe", "kind": stale, "action": "hold"}))
                self._resume = phase
                self._failsafe_kind = stale
                if phase is Phase.SWARMING:
                    self._pause_swarm(t.now_s)
                self._enter(Phase.HOLD, t.now_s, out)
                self.setpoint = "zero"
                return True
        return False

    def _failsafe(self, kind: str, action: str, now_s: float, out: list[Action], detail: str = "") -> None:
        entry = {"event": "failsafe", "kind": kind, "action": action}
        if detail:
            entry["detail"] = detail
        out.append(Log(entry))
        if self.phase is Phase.SWARMING:
            self._pause_swarm(now_s)
        if self.phase not in (Phase.FAILSAFE, Phase.HOLD):
            self._resume = self.phase
        elif self.phase is Phase.HOLD and self._resume is None:
            self._resume = Phase.READY
        self._failsafe_kind = kind
        self.setpoint = "none"  # stop sending at once
        self._pending = None
        self._enter(Phase.FAILSAFE, now_s, out)

    # ------------------------------------------------------------------ phases

    def _tick_connecting(self, t: Tick, out: list[Action]) -> None:
        if self._pending is None and t.now_s >= self._next_try_s:
            self._command("connect", t.now_s, out)

    def _tick_waiting_healthy(self, t: Tick, out: list[Action]) -> None:
        v = t.vehicle
        missing = []
        if not self._hb_fresh(t):
            missing.append("heartbeat")
        if v.gps_fix_type < 3:
            missing.append(f"GPS 3D fix (fix type {v.gps_fix_type})")
        if not self._position_fresh(t):
            missing.append("position")
        if not self._sensor_fresh(t):
            missing.append("sensor value")
        if v.autopilot is None:
            missing.append("known autopilot")
        if missing:
            if t.now_s - self._since_s > self.cfg.timeouts.healthy_s:
                self._finish(EXIT_ERROR, f"vehicle not healthy after {self.cfg.timeouts.healthy_s:g} s: "
                             f"no {', no '.join(missing)}", out)
            return
        if self.no_arm:
            if not v.armed:
                self._finish(EXIT_ERROR, "--no-arm: the vehicle is not armed (arm and take off first)", out)
                return
            if modes_match(self.flavour, control_mode(self.flavour), v.mode):
                self.in_control = True
                self._enter(Phase.READY, t.now_s, out)
                self.setpoint = "layer"
                return
            self._enter(Phase.TAKING_CONTROL, t.now_s, out)
            self._start_taking_control(t.now_s, out)
            return
        if v.armed:
            self._finish(EXIT_ERROR, "vehicle already armed: use --no-arm to attach to a flying vehicle", out)
            return
        self._enter(Phase.TAKING_CONTROL, t.now_s, out)
        self._start_taking_control(t.now_s, out)

    def _start_taking_control(self, now_s: float, out: list[Action]) -> None:
        if self.flavour == PX4:
            self.setpoint = "zero" if not self.no_arm else "layer"  # PX4 needs a stream before OFFBOARD
        else:
            self._command("take_control", now_s, out)

    def _tick_taking_control(self, t: Tick, out: list[Action]) -> None:
        if self._pending is not None or t.now_s < self._next_try_s:
            return
        if self.flavour == PX4 and t.now_s - self._since_s < self.cfg.setpoint.px4_prestream_s:
            return
        self._command("take_control", t.now_s, out)

    def _tick_arming(self, t: Tick, out: list[Action]) -> None:
        if self._pending is None and t.now_s >= self._next_try_s:
            self._command("arm", t.now_s, out)

    def _tick_takeoff(self, t: Tick, out: list[Action]) -> None:
        v = t.vehicle
        if math.isfinite(v.relative_alt_m) and v.relative_alt_m >= self.target_alt_m - self.cfg.layer.tolerance_m:
            self._enter(Phase.READY, t.now_s, out)
            self.setpoint = "layer"
            return
        if t.now_s - self._since_s > self.cfg.timeouts.takeoff_s:
            out.append(Log({"event": "failsafe", "kind": "takeoff_timeout", "action": "land"}))
            self._begin_end("land", EXIT_FAILSAFE, "take-off did not reach the layer in time", t.now_s, out)
            return
        if self.flavour != PX4 and self._pending is None and not self._takeoff_sent:
            if _climbing(v):
                # A take-off whose ACK was lost is answered FAILED on the retry,
                # because the vehicle is already climbing: it was accepted.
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
        if self._wait_done:
            self._start_swarm(t, out)
            return
        if t.ready_count >= self.wait_swarm:
            self._wait_done = True
            self._start_swarm(t, out)
        elif t.now_s - self._since_s > self.cfg.timeouts.wait_swarm_s:
            out.append(Log({"event": "info", "message": f"wait-swarm timeout: {t.ready_count}/"
                            f"{self.wait_swarm} ready after {self.cfg.timeouts.wait_swarm_s:g} s; starting"}))
            self._wait_done = True
            self._start_swarm(t, out)

    def _start_swarm(self, t: Tick, out: list[Action]) -> None:
        dt = self.cfg.rule.dt_s
        # steps fall on multiples of dt of the (GPS/NTP-synchronised) unix clock, so a swarm
        # that starts together also steps together
        self._next_step_unix = math.floor(t.unix_s / dt + 1.0 - 1e-9) * dt
        self._swarm_started_s = t.now_s
        self._enter(Phase.SWARMING, t.now_s, out)
        self.setpoint = "layer"  # until the first step

    def _pause_swarm(self, now_s: float) -> None:
        if self._swarm_started_s is not None:
            self._swarm_elapsed_s += now_s - self._swarm_started_s
            self._swarm_started_s = None

    def _swarm_over(self, now_s: float) -> bool:
        elapsed = self._swarm_elapsed_s + (now_s - self._swarm_started_s if self._swarm_started_s is not None else 0)
        if self.duration_s is not None and elapsed >= self.duration_s:
            return True
        return self.steps is not None and self.steps_done >= self.steps

    def _tick_swarming(self, t: Tick, out: list[Action]) -> None:
        assert self._next_step_unix is not None
        dt = self.cfg.rule.dt_s
        if t.unix_s < self._next_step_unix - 1e-6:
            return
        if self._swarm_over(t.now_s):
            self._begin_end(self.cfg.failsafe.end_action, EXIT_OK, "run complete", t.now_s, out)
            return
        scheduled_mono = t.now_s - (t.unix_s - self._next_step_unix)
        out.append(Step(self.steps_done, scheduled_mono))
        self.setpoint = "rule"
        self.steps_done += 1
        self._next_step_unix += dt
        if self._next_step_unix < t.unix_s - 1e-6:  # fell behind (a stall): skip, never burst
            self._next_step_unix = math.floor(t.unix_s / dt + 1.0) * dt

    def _tick_hold(self, t: Tick, out: list[Action]) -> None:
        self.setpoint = "zero"
        resume = self._resume or Phase.READY
        fresh = self._position_fresh(t) and (resume is Phase.TAKEOFF or self._sensor_fresh(t))
        if fresh:
            out.append(Log({"event": "info", "message": f"{self._failsafe_kind} cleared: resuming {resume.value}"}))
            self._resume_phase(resume, t, out)
            return
        if t.now_s - self._since_s > self.cfg.timeouts.hold_then_land_s:
            out.append(Log({"event": "failsafe", "kind": self._failsafe_kind, "action": "land"}))
            self._begin_end("land", EXIT_FAILSAFE, f"{self._failsafe_kind} for "
                            f"{self.cfg.timeouts.hold_then_land_s:g} s", t.now_s, out)

    def _resume_phase(self, resume: Phase, t: Tick, out: list[Action]) -> None:
        if resume is Phase.SWARMING:
            self._enter(Phase.SWARMING, t.now_s, out)
            self._swarm_started_s = t.now_s
            dt = self.cfg.rule.dt_s
            self._next_step_unix = math.floor(t.unix_s / dt + 1.0 - 1e-9) * dt
            self.setpoint = "layer"
        elif resume is Phase.TAKEOFF:
            self._enter(Phase.TAKEOFF, t.now_s, out)
            self.setpoint = "layer" if self.flavour == PX4 else "none"
        elif resume in (Phase.ENDING, Phase.LANDING):
            self._begin_end(self.cfg.failsafe.end_action if self._end_reason == "" else
                            {v: k for k, v in _END_MODES.items()}.get(self._end_mode, "land"),
                            self._exit_code_after_landing, self._end_reason or "resumed ending", t.now_s, out)
        else:
            self._enter(Phase.READY, t.now_s, out)
            self.setpoint = "layer"

    def _tick_failsafe(self, t: Tick, out: list[Action]) -> None:
        v = t.vehicle
        self.setpoint = "none"
        if self._failsafe_kind == "heartbeat_lost":
            if self._pending is not None:
                return
            if not self._hb_fresh(t):
                if t.now_s - self._since_s > self.cfg.timeouts.heartbeat_giveup_s:
                    self._finish(EXIT_HEARTBEAT, f"autopilot heartbeat lost for "
                                 f"{self.cfg.timeouts.heartbeat_giveup_s:g} s", out)
                return
            self._command("reconnect", t.now_s, out)
            return
        # pilot_mode_change, action wait: resume only when handed back in the control mode
        if v.armed and modes_match(self.flavour, control_mode(self.flavour), v.mode) and self._hb_fresh(t):
            resume = self._resume or Phase.READY
            if resume in (Phase.ENDING, Phase.LANDING):
                resume = Phase.READY
            if resume is Phase.SWARMING:
                resume = Phase.READY  # climb back to the layer first
            out.append(Log({"event": "info", "message": f"control handed back ({v.mode}): resuming"}))
            self._wait_done = True
            self._resume_phase(resume, t, out)
            return
        if not v.armed and (v.in_air is not True) and self._hb_fresh(t):
            self._finish(EXIT_PILOT, f"pilot took control; vehicle now disarmed in {v.mode}", out)

    def _tick_ending(self, t: Tick, out: list[Action]) -> None:
        self.setpoint = "zero"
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

    def _on_success(self, name: str, now_s: float, out: list[Action]) -> None:
        if name == "connect":
            self._enter(Phase.WAITING_HEALTHY, now_s, out)
        elif name == "take_control":
            self.in_control = True
            if self.no_arm:
                self._enter(Phase.READY, now_s, out)
                self.setpoint = "layer"
            else:
                self._enter(Phase.ARMING, now_s, out)
                self._command("arm", now_s, out)
        elif name == "arm":
            self._enter(Phase.TAKEOFF, now_s, out)
            self._takeoff_sent = False
            if self.flavour == PX4:
                self.setpoint = "layer"  # climb in OFFBOARD with velocity setpoints
            else:
                self.setpoint = "none"  # ArduPilot climbs on its own take-off command
                self._command("takeoff", now_s, out, self.target_alt_m)
        elif name == "takeoff":
            self._takeoff_sent = True
        elif name == "set_mode":
            if self.phase is Phase.ENDING:
                if self._end_mode == "LOITER":
                    self.setpoint = "none"
                    self._enter(Phase.DONE, now_s, out)
                    self._finish(self._exit_code_after_landing, self._end_reason, out)
                else:
                    self._enter(Phase.LANDING, now_s, out)
                    self.setpoint = "none"
        elif name == "reconnect":
            out.append(Log({"event": "info", "message": "autopilot heartbeat back: streams requested"}))
            # resume only if still in control; the next tick's checks decide
            self._failsafe_kind = ""
            self._enter_resume_checked(self._resume or Phase.READY, now_s, out)
        elif name == "disarm":
            pass

    def _enter_resume_checked(self, resume: Phase, now_s: float, out: list[Action]) -> None:
        """After a reconnect, go back to `resume`; the next tick's mode check hands off if not in control."""
        if resume is Phase.SWARMING:
            self._enter(Phase.SWARMING, now_s, out)
            self._swarm_started_s = now_s
            dt = self.cfg.rule.dt_s
            unix = now_s + self._last_unix_offset
            self._next_step_unix = math.floor(unix / dt + 1.0 - 1e-9) * dt
            self.setpoint = "layer"
        elif resume is Phase.HOLD:
            self._enter(Phase.HOLD, now_s, out)
            self.setpoint = "zero"
        elif resume in (Phase.LANDING,):
            self._enter(Phase.LANDING, now_s, out)
        elif resume is Phase.ENDING:
            self._enter(Phase.ENDING, now_s, out)
        elif resume is Phase.TAKEOFF:
            self._enter(Phase.TAKEOFF, now_s, out)
            self.setpoint = "layer" if self.flavour == PX4 else "none"
        elif resume is Phase.ARMING:
            self._enter(Phase.ARMING, now_s, out)
        else:
            self._enter(Phase.READY, now_s, out)
            self.setpoint = "layer"

    def _on_failure(self, name: str, error: str, now_s: float, out: list[Action]) -> None:
        self._retries += 1
        self._next_try_s = now_s + self.cfg.timeouts.retry_s
        out.append(Log({"event": "info", "message": f"{name} failed (try {self._retries}): {error}"}))
        if name == "connect":
            if now_s - self._started_s > self.cfg.timeouts.connect_s:
                self._finish(EXIT_ERROR, f"cannot connect to the vehicle: {error}", out)
            return
        if name == "reconnect":
            return  # the failsafe tick retries while the heartbeat is fresh
        if self._retries < _MAX_RETRIES:
            return  # the phase's tick retries after retry_s
        if name in ("take_control", "arm"):
            self.setpoint = "none"
            self._finish(EXIT_ERROR, f"{name} failed: {error}", out)
        elif name == "takeoff":
            out.append(Log({"event": "failsafe", "kind": "takeoff_failed", "action": "land"}))
            self._begin_end("land", EXIT_FAILSAFE, f"take-off failed: {error}", now_s, out)
        elif name == "set_mode":
            if self._end_mode != "LAND":
                out.append(Log({"event": "info", "message": f"{self._end_mode} refused: landing instead"}))
                self._end_mode = "LAND"
                self._retries = 0
            else:
                self._finish(EXIT_ERROR, f"cannot switch to LAND: {error}", out)
        elif name == "disarm":
            pass

    # ------------------------------------------------------------------ helpers

    def _begin_end(self, action: str, code: int, reason: str, now_s: float, out: list[Action]) -> None:
        if self.phase is Phase.SWARMING:
            self._pause_swarm(now_s)
        self._end_mode = _END_MODES[action]
        self._exit_code_after_landing = code
        self._end_reason = reason
        self._retries = 0
        self._next_try_s = now_s
        self._pending = None
        self._enter(Phase.ENDING, now_s, out)
        self.setpoint = "zero"
        self._command("set_mode", now_s, out, self._end_mode)

    def _command(self, name: str, now_s: float, out: list[Action], arg: object = None) -> None:
        self._next_id += 1
        cmd = Command(self._next_id, name, arg)
        self._pending = _Pending(cmd, now_s)
        out.append(cmd)

    def _enter(self, phase: Phase, now_s: float, out: list[Action]) -> None:
        if phase is not self.phase or not out and self._since_s == 0.0 and phase is Phase.CONNECTING:
            out.append(Log({"event": "phase", "phase": phase.value}))
        self.phase = phase
        self._since_s = now_s
        if phase is not Phase.LANDING:
            self._landed_since_s = None

    def _finish(self, code: int, reason: str, out: list[Action]) -> None:
        if self.exit is None:
            self.exit = Exit(code, reason)
            out.append(self.exit)
