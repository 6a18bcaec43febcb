"""The lifecycle's state and the helpers every part of it uses (issuing commands, entering a
phase, beginning the end action, finishing). The phases live in ground.py, flight.py and
flight_safety.py, the operator's commands in operator.py; lifecycle.py puts them together."""

from __future__ import annotations

from dataclasses import dataclass, field

from shiner_uav.agent.actions import EXIT_OK, FLIGHT_STATE, Action, Command, Exit, Log, Phase
from shiner_uav.agent.config import AgentConfig
from shiner_uav.agent.sensor_watch import SensorWatch
from shiner_uav.bus.wire import FlightState
from shiner_uav.core.geodesy import GeoPoint
from shiner_uav.link.base import VehicleState
from shiner_uav.link.modes import control_mode

END_MODES = {"land": "LAND", "rtl": "RTL", "hold": "LOITER"}


@dataclass
class Pending:
    command: Command
    sent_s: float


@dataclass
class LifecycleState:
    """Everything the lifecycle remembers; see Lifecycle for the behaviour."""

    cfg: AgentConfig
    sysid: int
    steps: int | None = None  # stop after this many steps ...
    duration_s: float | None = None  # ... or after this long swarming
    no_arm: bool = False  # attach to a vehicle already flying in GUIDED/OFFBOARD
    wait_swarm: int = 1  # vehicles (self included) that must be ready before stepping
    go_now: bool = False  # the operator's go is given at start (--go now)

    phase: Phase = Phase.CONNECTING
    setpoint: str = "none"  # "none" | "zero" | "layer" | "rule": what the runner streams
    steps_done: int = 0
    exit: Exit | None = None
    in_control: bool = False
    flavour: str | None = None
    reference: GeoPoint | None = None  # the swarm frame's origin (config, the go, or own home)
    reference_source: str = ""  # "config" | "go" | "home"
    waiting_for: list[str] = field(default_factory=list)  # what the agent waits for now (status, logs)

    _next_id: int = 0
    _pending: Pending | None = None
    _since_s: float = 0.0
    _started_s: float = 0.0
    _connected_s: float = 0.0
    _retries: int = 0
    _next_try_s: float = 0.0
    _vehicle: VehicleState = field(default_factory=VehicleState)
    _now_s: float = 0.0
    _next_wait_log_s: float = 0.0
    # the operator's go
    _go_s: float | None = None  # when the go was received (None: no go, or cancelled)
    _go_held: bool = False  # a hold on the ground: the go waits for resume
    _window_s: float = 0.0  # start of the take-control / arm / take-off window
    _hb_lost: bool = False  # the heartbeat was lost on the ground: ask for the streams again
    _streams_asked_s: float = 0.0
    # flight
    _resume: Phase | None = None
    _failsafe_kind: str = ""
    _failsafe_detail: str = ""
    _hold: dict[str, tuple[str, float]] = field(default_factory=dict)  # reason -> (kind, since)
    _exit_code_after_landing: int = EXIT_OK
    _end_reason: str = ""
    _end_mode: str = "LAND"
    _end_on_reconnect: str = ""  # an operator's land/rtl received while the autopilot was silent
    _swarm_started_s: float | None = None
    _swarm_elapsed_s: float = 0.0
    _grid_origin_s: float | None = None  # monotonic time of step grid point 0 (set once)
    _next_step_s: float | None = None
    _wait_done: bool = False
    _landed_since_s: float | None = None
    _signalled: int = 0
    _battery_tripped: bool = False
    _ground_disarm_sent: bool = False
    _armed_seen: bool = False
    _takeoff_sent: bool = False

    _sensor_watch: SensorWatch = field(init=False)

    def __post_init__(self) -> None:
        if self.cfg.reference is not None and self.reference is None:
            self.reference, self.reference_source = self.cfg.reference, "config"
        self._sensor_watch = SensorWatch(self.cfg.health.sensor_stuck_m)

    # ------------------------------------------------------------------ read-outs
    @property
    def flight_state(self) -> FlightState:
        """What to publish on the bus."""
        return FLIGHT_STATE[self.phase]

    @property
    def target_alt_m(self) -> float:
        """This vehicle's altitude layer, metres above home."""
        return self.cfg.layer.altitude_m(self.sysid)

    @property
    def failsafe_kind(self) -> str:
        """The failsafe the vehicle is in (heartbeat_lost, pilot_mode_change, autopilot_failsafe), or ""."""
        return self._failsafe_kind if self.phase is Phase.FAILSAFE else ""

    @property
    def holding_for(self) -> list[str]:
        """Why the vehicle holds (operator, position_stale, gps_lost, sensor_stale), if it does."""
        return [kind for kind, _ in self._hold.values()] if self.phase is Phase.HOLD else []

    def _control_mode(self) -> str:
        return control_mode(self.flavour)

    # ------------------------------------------------------------------ helpers
    def _command(self, name: str, now_s: float, out: list[Action], arg: object = None) -> None:
        self._next_id += 1
        cmd = Command(self._next_id, name, arg)
        self._pending = Pending(cmd, now_s)
        out.append(cmd)

    def _enter(self, phase: Phase, now_s: float, out: list[Action]) -> None:
        if phase is not self.phase or not out and self._since_s == 0.0 and phase is Phase.CONNECTING:
            out.append(Log({"event": "phase", "phase": phase.value}))
        self.phase = phase
        self._since_s = now_s
        # the first "waiting" line 1 s into a phase (the streams have arrived), then every waiting_log_s
        self._next_wait_log_s = now_s + min(1.0, self.cfg.timeouts.waiting_log_s)
        if phase is not Phase.LANDING:
            self._landed_since_s = None

    def _finish(self, code: int, reason: str, out: list[Action]) -> None:
        if self.exit is None:
            self.exit = Exit(code, reason)
            out.append(self.exit)

    def _pause_swarm(self, now_s: float) -> None:
        if self._swarm_started_s is not None:
            self._swarm_elapsed_s += now_s - self._swarm_started_s
            self._swarm_started_s = None

    def _begin_end(self, action: str, code: int, reason: str, now_s: float, out: list[Action]) -> None:
        """The end action (land | rtl | hold): switch the mode, then wait for the landing."""
        if self.phase is Phase.SWARMING:
            self._pause_swarm(now_s)
        self._end_mode = END_MODES[action]
        self._exit_code_after_landing = code
        self._end_reason = reason
        self._hold.clear()
        self._retries = 0
        self._next_try_s = now_s
        self._pending = None
        self._enter(Phase.ENDING, now_s, out)
        self.setpoint = "zero"
        self._command("set_mode", now_s, out, self._end_mode)

    def _throttled_log(self, now_s: float, out: list[Action], fields: dict) -> None:
        """A "waiting" log line at most every timeouts.waiting_log_s."""
        if now_s >= self._next_wait_log_s:
            self._next_wait_log_s = now_s + self.cfg.timeouts.waiting_log_s
            out.append(Log(fields))
