"""The ground phases: connecting, waiting_healthy, waiting_go, taking_control, arming.

A real autopilot refuses to arm for ~40 s after a cold boot while its EKF starts, and says why
in STATUSTEXT ("PreArm: ..."). So the agent waits until the autopilot reports a real position
(health.py), then waits for the operator's go, checks the hard limits, and takes control and
arms, retrying within timeouts.arm_window_s (the autopilot's latest reason in every log line and
in the exit reason). A vehicle the autopilot disarms on the ground (DISARM_DELAY, PX4
COM_DISARM_PRFLT) while a slow take-off is under way is armed again, within the same window.
"""

from __future__ import annotations

from shiner_uav.agent.actions import (
    EXIT_ERROR,
    EXIT_FAILSAFE,
    EXIT_LIMIT,
    STARTING_PHASES,
    Action,
    Log,
    Phase,
    Tick,
)
from shiner_uav.agent.hard_limits import home_reference, position_problem
from shiner_uav.agent.health import airborne, autopilot_says, ground_missing, heartbeat_fresh
from shiner_uav.agent.machine import LifecycleState
from shiner_uav.link.modes import PX4, modes_match

_STREAM_WATCHDOG_S = 5.0  # heartbeat fresh but no position this long: ask for the streams again
_STREAM_REASK_S = 10.0


class GroundPhases(LifecycleState):
    """Ticks of the ground phases and the results of the ground commands."""

    def _says(self) -> str:
        text = autopilot_says(self._vehicle, self._now_s)
        return f"; autopilot: {text}" if text else ""

    def _ground_link_watch(self, t: Tick, out: list[Action]) -> bool:
        """Heartbeat lost on the ground: stop taking off; when it is back (a rebooted autopilot
        forgets the stream rates) ask for the streams again. True if the tick is handled."""
        v = t.vehicle
        if not heartbeat_fresh(v, t.now_s, self.cfg):
            if not self._hb_lost:
                self._hb_lost = True
                out.append(Log({"event": "info", "message": "autopilot heartbeat lost on the ground: waiting"}))
                if self.phase in STARTING_PHASES and not v.armed:
                    self._pending = None
                    self.setpoint = "none"
                    self._enter(Phase.WAITING_HEALTHY, t.now_s, out)
            return False
        if self._pending is not None:
            return False
        no_position = v.position_time_s is None or t.now_s - v.position_time_s > _STREAM_WATCHDOG_S
        if self._hb_lost or (no_position and t.now_s - self._streams_asked_s > _STREAM_REASK_S):
            self._hb_lost = False
            self._streams_asked_s = t.now_s
            self._command("request_streams", t.now_s, out)
            return True
        return False

    # ------------------------------------------------------------------ phases
    def _tick_connecting(self, t: Tick, out: list[Action]) -> None:
        if self._pending is None and t.now_s >= self._next_try_s:
            self._command("connect", t.now_s, out)

    def _tick_waiting_healthy(self, t: Tick, out: list[Action]) -> None:
        if self._ground_link_watch(t, out):
            return
        missing = ground_missing(t.vehicle, t.now_s, self.cfg)
        if not missing:
            self.waiting_for = []
            out.append(Log({"event": "info", "message": "vehicle healthy: GPS fix, EKF position, pre-arm checks"}))
            if self._go_s is not None and not self._go_held:
                self._begin_takeoff(t, out)
            else:
                self._enter(Phase.WAITING_GO, t.now_s, out)
                self.waiting_for = ["the operator's go"]
            return
        self.waiting_for = missing
        self._throttled_log(t.now_s, out, {"event": "waiting", "phase": self.phase.value, "for": missing,
                                           "autopilot": autopilot_says(t.vehicle, t.now_s)})
        if self._go_s is None:
            return  # no go: wait on the ground for as long as it takes
        waited = t.now_s - max(self._go_s, self._connected_s)
        if waited > self.cfg.timeouts.healthy_s:
            reason = (f"vehicle not healthy after {self.cfg.timeouts.healthy_s:g} s: no {', no '.join(missing)}"
                      f"{self._says()}")
            if self.go_now:
                self._finish(EXIT_ERROR, reason, out)
            else:
                self._drop_go(t.now_s, out, reason)

    def _tick_waiting_go(self, t: Tick, out: list[Action]) -> None:
        if self._ground_link_watch(t, out):
            return
        missing = ground_missing(t.vehicle, t.now_s, self.cfg)
        if missing:
            out.append(Log({"event": "info", "message": f"not healthy any more: no {', no '.join(missing)}"}))
            self._enter(Phase.WAITING_HEALTHY, t.now_s, out)
            self.waiting_for = missing
            return
        if self._go_s is not None and not self._go_held:
            self._begin_takeoff(t, out)
            return
        self.waiting_for = ["resume (take-off held)" if self._go_s is not None else "the operator's go"]
        self._throttled_log(t.now_s, out, {"event": "waiting", "phase": self.phase.value, "for": self.waiting_for})

    def _begin_takeoff(self, t: Tick, out: list[Action]) -> None:
        """Healthy, with a go: resolve the reference, check the hard limits, take control."""
        v = t.vehicle
        if self.reference is None and self.go_now:
            self.reference, self.reference_source = home_reference(v), "home"
            if self.reference is not None:
                out.append(Log({"event": "info", "message": (
                    f"no reference point configured: using this vehicle's home ({self.reference.lat_deg:.7f}, "
                    f"{self.reference.lon_deg:.7f}, {self.reference.alt_m:.1f} m) as the reference")}))
        problem = position_problem(v, self.reference, self.cfg)
        if problem is not None:
            out.append(Log({"event": "failsafe", "kind": "hard_limit", "action": "refuse", "detail": problem}))
            if self.go_now:
                self._finish(EXIT_LIMIT, f"refused to take control: {problem}", out)
            else:
                self._drop_go(t.now_s, out, f"refused to take control: {problem}")
            return
        self.waiting_for = []
        self._window_s = t.now_s
        self._retries = 0
        if self.no_arm:
            if not v.armed:
                self._finish(EXIT_ERROR, "--no-arm: the vehicle is not armed (arm and take off first)", out)
                return
            if modes_match(self.flavour, self._control_mode(), v.mode):
                self.in_control = True
                self._enter(Phase.READY, t.now_s, out)
                self.setpoint = "layer"
                return
        elif v.armed:
            self._finish(EXIT_ERROR, "vehicle already armed: use --no-arm to attach to a flying vehicle", out)
            return
        self._enter(Phase.TAKING_CONTROL, t.now_s, out)
        self._start_taking_control(t.now_s, out)

    def _drop_go(self, now_s: float, out: list[Action], reason: str) -> None:
        """The go cannot be carried out: forget it and wait on the ground for the next one."""
        self._go_s = None
        self._go_held = False
        out.append(Log({"event": "info", "message": f"go dropped: {reason}"}))
        if self.phase is not Phase.WAITING_HEALTHY:
            self._enter(Phase.WAITING_GO, now_s, out)

    def _abort_on_ground(self, now_s: float, out: list[Action], hold: bool) -> None:
        """Stop a take-off that has not left the ground: disarm if armed; the go is held (hold)
        or cancelled (land/rtl)."""
        armed = self._vehicle.armed
        self._pending = None
        self.setpoint = "none"
        self.in_control = False
        self._takeoff_sent = False
        if hold:
            self._go_held = True
        else:
            self._go_s = None
            self._go_held = False
        self._enter(Phase.WAITING_GO, now_s, out)
        if armed:
            self._command("disarm", now_s, out)

    def _start_taking_control(self, now_s: float, out: list[Action]) -> None:
        if self.flavour == PX4:
            self.setpoint = "zero" if not self.no_arm else "layer"  # PX4 needs a stream before OFFBOARD
        else:
            self._command("take_control", now_s, out)

    def _tick_taking_control(self, t: Tick, out: list[Action]) -> None:
        if self._ground_link_watch(t, out) or self._pending is not None or t.now_s < self._next_try_s:
            return
        if self.flavour == PX4 and t.now_s - self._since_s < self.cfg.setpoint.px4_prestream_s:
            return
        self._command("take_control", t.now_s, out)

    def _tick_arming(self, t: Tick, out: list[Action]) -> None:
        if self._ground_link_watch(t, out):
            return
        if self._pending is None and t.now_s >= self._next_try_s:
            self._command("arm", t.now_s, out)
        elif self._pending is None:
            self._throttled_log(t.now_s, out, {"event": "waiting", "phase": self.phase.value,
                                               "for": ["arming accepted"],
                                               "autopilot": autopilot_says(t.vehicle, t.now_s)})

    def _disarmed_before_takeoff(self, t: Tick, out: list[Action]) -> bool:
        """TAKEOFF on the ground and the autopilot disarmed (DISARM_DELAY / COM_DISARM_PRFLT while
        a slow take-off command was under way): arm again within the window. True if handled."""
        v = t.vehicle
        if v.armed or airborne(v) or v.in_air is True:
            return False
        self._pending = None
        self._takeoff_sent = False
        if t.now_s - self._window_s > self.cfg.timeouts.arm_window_s:
            self._give_up("takeoff", "the autopilot disarmed on the ground before the take-off", t.now_s, out)
            return True
        out.append(Log({"event": "info", "message": "the autopilot disarmed on the ground before the take-off "
                        f"(DISARM_DELAY): arming again{self._says()}"}))
        self.setpoint = "zero" if self.flavour == PX4 else "none"
        self._enter(Phase.ARMING, t.now_s, out)
        self._next_try_s = t.now_s
        return True

    # ------------------------------------------------------------------ command results
    def _ground_success(self, name: str, now_s: float, out: list[Action]) -> None:
        if name == "connect":
            self._connected_s = now_s
            self._streams_asked_s = now_s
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

    def _ground_failure(self, name: str, error: str, now_s: float, out: list[Action]) -> None:
        """take_control / arm / takeoff refused: retry within the window, then give up."""
        delay = self.cfg.timeouts.arm_retry_s if name == "arm" else self.cfg.timeouts.retry_s
        self._next_try_s = now_s + delay
        says = self._says()
        out.append(Log({"event": "info", "message": f"{name} failed (try {self._retries}): {error}{says}"}))
        if now_s - self._window_s > self.cfg.timeouts.arm_window_s:
            self._give_up(name, error, now_s, out)

    def _give_up(self, name: str, error: str, now_s: float, out: list[Action]) -> None:
        window = self.cfg.timeouts.arm_window_s
        reason = f"{name} failed for {window:g} s: {error}{self._says()}"
        if name == "takeoff":
            out.append(Log({"event": "failsafe", "kind": "takeoff_failed", "action": "land"}))
            self._begin_end("land", EXIT_FAILSAFE, f"take-off failed: {error}", now_s, out)
            return
        self.setpoint = "none"
        if self.go_now:
            self._finish(EXIT_ERROR, reason, out)
        else:
            self._abort_on_ground(now_s, out, hold=False)
            out.append(Log({"event": "info", "message": f"go dropped: {reason}"}))
