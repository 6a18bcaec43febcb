"""Safety in the air: the checks every tick in control, the hold and failsafe phases, the way back.

Hold (zero velocity): the operator's hold, or own position / sensor stale; a hold other than the
operator's lands after timeouts.hold_then_land_s. Failsafe (hands off, nothing sent): a pilot or
the autopilot's own failsafe took over (resume only when handed back in the control mode), or the
autopilot's heartbeat was lost (reconnect, or exit after heartbeat_giveup_s). A hold or failsafe
resumes the phase it interrupted (swarming on the same step grid); an autopilot that rebooted in
the air is never armed again.
"""

from __future__ import annotations

from shiner_uav.agent.actions import (
    AIR_PHASES,
    ENDING_PHASES,
    EXIT_FAILSAFE,
    EXIT_HEARTBEAT,
    EXIT_OK,
    EXIT_PILOT,
    Action,
    Log,
    Phase,
    Tick,
)
from shiner_uav.agent.flight import FlightPhases
from shiner_uav.agent.health import (
    GPS_GLITCH,
    GPS_LOST,
    POSITION_STALE,
    airborne,
    climbing,
    heartbeat_fresh,
    judge_position,
    sensor_fresh,
)
from shiner_uav.agent.machine import END_MODES
from shiner_uav.link.modes import PX4, modes_match

_AUTOPILOT_FAILSAFE_TEXT_S = 3.0  # a mode change this soon after a STATUSTEXT naming a failsafe is the autopilot's


class FlightSafety(FlightPhases):
    """The failsafes and holds in the air, their phases and the recovery from them."""

    # ------------------------------------------------------------------ checks in the air
    def _expected_modes(self) -> tuple[str, ...]:
        if self.phase is Phase.LANDING:
            return (self._end_mode, "LAND") if self._end_mode == "RTL" else (self._end_mode,)
        return (self._control_mode(),)

    def _air_checks(self, t: Tick, out: list[Action]) -> bool:
        """Failsafes common to the phases in control; True if one fired (the tick is handled)."""
        v = t.vehicle
        phase = self.phase
        monitored = phase in AIR_PHASES or phase in ENDING_PHASES or phase is Phase.ARMING
        if not monitored or not self.in_control:
            return False
        if not heartbeat_fresh(v, t.now_s, self.cfg):  # autopilot silent: hands off, wait for it
            self._failsafe("heartbeat_lost", "stop_and_reconnect", t.now_s, out)
            return True
        if self._pending is not None and self._pending.command.name in ("set_mode", "take_control"):
            return False  # our own mode change is under way
        mode_ok = any(modes_match(self.flavour, m, v.mode) for m in self._expected_modes())
        on_ground = phase is Phase.TAKEOFF and v.in_air is not True and not airborne(v)
        armed_lost = (self._armed_seen and not v.armed and not on_ground
                      and phase in (Phase.TAKEOFF, Phase.READY, Phase.SWARMING, Phase.HOLD))
        if (not mode_ok or armed_lost) and self._rebooted_in_air(t, out):
            return True
        if not mode_ok or armed_lost:
            what = f"mode {v.mode}" if not mode_ok else "disarmed"
            text = v.failsafe_text if v.failsafe_text_time_s is not None and \
                t.now_s - v.failsafe_text_time_s <= _AUTOPILOT_FAILSAFE_TEXT_S else ""
            position_hold = phase is Phase.HOLD and any(k in (GPS_LOST, POSITION_STALE, GPS_GLITCH)
                                                        for k, _ in self._hold.values())
            landing = v.armed and modes_match(self.flavour, "LAND", v.mode)
            if landing and phase in AIR_PHASES and (text or position_hold):
                # ArduCopter's EKF failsafe (ekf_check.cpp: "EKF variance", then LAND) or PX4's
                # "no position estimate, landing": the landing the agent would have begun itself
                detail = f"{what}: {text}" if text else f"{what} while holding without a position"
                self._follow_autopilot_landing(detail, t.now_s, out)
                return True
            if text:
                self._failsafe("autopilot_failsafe", "stop", t.now_s, out, detail=f"{what}: {text}")
                return True
            action = self.cfg.failsafe.pilot_mode_change
            self._failsafe("pilot_mode_change", action, t.now_s, out, detail=what)
            if action == "exit":
                self._finish(EXIT_PILOT, f"pilot took control ({what})", out)
            return True
        if phase not in AIR_PHASES:
            return False
        pct = v.battery_remaining_pct
        if pct is not None and pct < self.cfg.failsafe.battery_low_pct and not self._battery_tripped:
            self._battery_tripped = True
            action = self.cfg.failsafe.battery_low
            out.append(Log({"event": "failsafe", "kind": "battery_low", "action": action, "battery_pct": pct}))
            self._begin_end(action, EXIT_FAILSAFE, f"battery low ({pct:.0f}%)", t.now_s, out)
            return True
        if phase in (Phase.READY, Phase.SWARMING) or (phase is Phase.TAKEOFF and self.flavour == PX4):
            stale = self._stale_reasons(t, phase)
            if stale:
                for key, (kind, detail) in stale.items():
                    out.append(Log({"event": "failsafe", "kind": kind, "action": "hold", "detail": detail}))
                    self._enter_hold(key, kind, t.now_s, out)
                return True
        return False

    def _stale_reasons(self, t: Tick, resume: Phase) -> dict[str, tuple[str, str]]:
        """What makes the vehicle hold now: {"position"|"sensor": (kind, detail)}."""
        reasons: dict[str, tuple[str, str]] = {}
        pos = judge_position(t.vehicle, t.now_s, self.cfg)
        if not pos.ok:
            reasons["position"] = (pos.kind, pos.detail)
        if resume is not Phase.TAKEOFF:
            if not sensor_fresh(t.vehicle, t.now_s, self.cfg):
                reasons["sensor"] = ("sensor_stale", "no fresh sensor value")
            elif self._sensor_watch.problem is not None:
                reasons["sensor"] = ("sensor_stuck", self._sensor_watch.problem)
        return reasons

    def _enter_hold(self, key: str, kind: str, now_s: float, out: list[Action]) -> None:
        """Hold (zero velocity) for `key` ("operator", "position", "sensor")."""
        if self.phase is not Phase.HOLD:
            self._resume = self.phase
            if self.phase is Phase.SWARMING:
                self._pause_swarm(now_s)
            self._enter(Phase.HOLD, now_s, out)
        self._hold.setdefault(key, (kind, now_s))
        self.setpoint = "zero"

    def _rebooted_in_air(self, t: Tick, out: list[Action]) -> bool:
        """Heard, disarmed in a mode not ours, and its telemetry gone: the autopilot rebooted (it forgets
        the stream rates the agent asked for; a pilot's take-over keeps them). A reboot quicker than
        heartbeat_lost_s is never seen as a heartbeat loss. Stop and exit: never arm again in the air."""
        v = t.vehicle
        if v.armed or not self._armed_seen or self.phase not in AIR_PHASES:
            return False
        if v.position_time_s is not None and t.now_s - v.position_time_s <= self.cfg.timeouts.position_stale_s:
            return False
        self._failsafe("autopilot_reboot", "exit", t.now_s, out,
                       detail=f"disarmed in {v.mode} and no GLOBAL_POSITION_INT: the autopilot rebooted")
        self._finish(EXIT_HEARTBEAT, f"the autopilot came back disarmed in {v.mode} with its telemetry gone "
                     "(rebooted?)", out)
        return True

    def _follow_autopilot_landing(self, detail: str, now_s: float, out: list[Action]) -> None:
        """The autopilot's own failsafe switched to LAND: send nothing, watch the landing as the agent's
        own (a pilot switching away from LAND still takes over), exit with EXIT_FAILSAFE once disarmed."""
        out.append(Log({"event": "failsafe", "kind": "autopilot_failsafe", "action": "land", "detail": detail}))
        if self.phase is Phase.SWARMING:
            self._pause_swarm(now_s)
        self._end_mode = "LAND"
        self._exit_code_after_landing = EXIT_FAILSAFE
        self._end_reason = f"the autopilot's failsafe ended the flight ({detail}); landed"
        self._hold.clear()
        self._pending = None
        self.setpoint = "none"
        self._enter(Phase.LANDING, now_s, out)

    def _failsafe(self, kind: str, action: str, now_s: float, out: list[Action], detail: str = "") -> None:
        entry = {"event": "failsafe", "kind": kind, "action": action}
        if detail:
            entry["detail"] = detail
        out.append(Log(entry))
        if self.phase is Phase.SWARMING:
            self._pause_swarm(now_s)
        if self.phase is not Phase.FAILSAFE:
            self._resume = self.phase if self.phase is not Phase.HOLD else (self._resume or Phase.READY)
        self._failsafe_kind, self._failsafe_detail = kind, detail
        self.setpoint = "none"  # stop sending at once
        self._pending = None
        self._enter(Phase.FAILSAFE, now_s, out)

    # ------------------------------------------------------------------ hold and failsafe
    def _tick_hold(self, t: Tick, out: list[Action]) -> None:
        self.setpoint = "zero"
        resume = self._resume or Phase.READY
        stale = self._stale_reasons(t, resume)
        for key in [k for k in self._hold if k != "operator" and k not in stale]:
            kind, _ = self._hold.pop(key)
            out.append(Log({"event": "info", "message": f"{kind} cleared"}))
        for key, (kind, detail) in stale.items():
            if key not in self._hold:
                out.append(Log({"event": "failsafe", "kind": kind, "action": "hold", "detail": detail}))
                self._hold[key] = (kind, t.now_s)
        for key, (kind, since) in self._hold.items():
            if key != "operator" and t.now_s - since > self.cfg.timeouts.hold_then_land_s:
                out.append(Log({"event": "failsafe", "kind": kind, "action": "land"}))
                self._begin_end("land", EXIT_FAILSAFE, f"{kind} for {self.cfg.timeouts.hold_then_land_s:g} s",
                                t.now_s, out)
                return
        if not self._hold:
            out.append(Log({"event": "info", "message": f"hold over: resuming {resume.value}"}))
            self._resume_to(resume, t.now_s, out)

    def _resume_to(self, resume: Phase, now_s: float, out: list[Action]) -> None:
        """Go back to a flight phase after a hold or a failsafe."""
        v = self._vehicle
        if resume is Phase.SWARMING and self._grid_origin_s is not None:
            self._enter(Phase.SWARMING, now_s, out)
            self._swarm_started_s = now_s
            self._next_step_s = self._next_grid_s(now_s)
            self.setpoint = "layer"
        elif resume is Phase.TAKEOFF:
            self._enter(Phase.TAKEOFF, now_s, out)
            # a velocity setpoint ended ArduPilot's own take-off: climb with setpoints from here
            if self.flavour == PX4 or climbing(v):
                self.setpoint, self._takeoff_sent = "layer", True
            else:
                self.setpoint, self._takeoff_sent = "none", False
        elif resume in ENDING_PHASES:
            action = {mode: name for name, mode in END_MODES.items()}.get(self._end_mode, "land")
            self._begin_end(action, self._exit_code_after_landing, self._end_reason or "resumed ending", now_s, out)
        elif resume is Phase.HOLD or "operator" in self._hold:
            self._hold.setdefault("operator", ("operator", now_s))
            self._enter(Phase.HOLD, now_s, out)
            self.setpoint = "zero"
        else:
            self._enter(Phase.READY, now_s, out)
            self.setpoint = "layer"

    def _tick_failsafe(self, t: Tick, out: list[Action]) -> None:
        v = t.vehicle
        self.setpoint = "none"
        fresh = heartbeat_fresh(v, t.now_s, self.cfg)
        if self._failsafe_kind == "heartbeat_lost":
            if self._pending is not None:
                return
            if not fresh:
                if t.now_s - self._since_s > self.cfg.timeouts.heartbeat_giveup_s:
                    self._finish(EXIT_HEARTBEAT, f"autopilot heartbeat lost for "
                                 f"{self.cfg.timeouts.heartbeat_giveup_s:g} s", out)
                return
            self._command("reconnect", t.now_s, out)
            return
        # pilot or the autopilot's own failsafe: resume only when handed back in the control mode
        if v.armed and modes_match(self.flavour, self._control_mode(), v.mode) and fresh:
            resume = self._resume or Phase.READY
            if resume in ENDING_PHASES or resume is Phase.SWARMING:
                resume = Phase.READY  # climb back to the layer first
            out.append(Log({"event": "info", "message": f"control handed back ({v.mode}): resuming"}))
            self._wait_done = True
            self._resume_to(resume, t.now_s, out)
            return
        if not v.armed and v.in_air is not True and fresh:
            if self._failsafe_kind == "autopilot_failsafe":
                self._finish(EXIT_FAILSAFE, f"the autopilot's failsafe ended the flight ({self._failsafe_detail}); "
                             f"vehicle disarmed in {v.mode}", out)
            elif modes_match(self.flavour, self._control_mode(), v.mode):
                # still in our own mode: nobody took control; the autopilot disarmed it on the ground
                self._finish(EXIT_FAILSAFE, f"the autopilot disarmed the vehicle on the ground in {v.mode}", out)
            else:
                self._finish(EXIT_PILOT, f"pilot took control; vehicle now disarmed in {v.mode}", out)

    # ------------------------------------------------------------------ reconnect
    def _after_reconnect(self, now_s: float, out: list[Action]) -> None:
        """The heartbeat is back and the streams are asked for: resume only if still in control
        (the next tick's mode check hands off otherwise)."""
        v = self._vehicle
        out.append(Log({"event": "info", "message": "autopilot heartbeat back: streams requested"}))
        resume = self._resume or Phase.READY
        self._failsafe_kind = ""
        if not v.armed and (resume is Phase.ARMING or (resume is Phase.TAKEOFF and v.in_air is not True)):
            # back on the ground, disarmed (a rebooted autopilot is in its boot mode): start over
            out.append(Log({"event": "info", "message": f"the autopilot came back disarmed in {v.mode} on the "
                            "ground: taking control again once healthy"}))
            self.in_control, self.setpoint, self._takeoff_sent = False, "none", False
            self._enter(Phase.WAITING_HEALTHY, now_s, out)
            return
        if not v.armed and self._armed_seen:
            self._finish(EXIT_HEARTBEAT, f"the autopilot came back disarmed in {v.mode} after a heartbeat loss "
                         "(rebooted?)", out)
            return
        if self._end_on_reconnect:
            action, self._end_on_reconnect = self._end_on_reconnect, ""
            self._begin_end(action, EXIT_OK, f"operator {action}", now_s, out)
            return
        if resume is Phase.ARMING:  # still in control, not armed yet: arm again
            self._enter(Phase.ARMING, now_s, out)
            self._next_try_s = now_s
            return
        if resume in (Phase.ENDING, Phase.LANDING):
            self._enter(resume, now_s, out)
            return
        self._resume_to(resume, now_s, out)
