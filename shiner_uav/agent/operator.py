"""The operator's commands: go, hold, resume, land, rtl; a well-defined answer in every phase.

`operator(kind, now_s, reference=None, targets=None) -> (accepted, detail, actions)`:

| phase                           | go                         | hold                     | resume                 | land / rtl              |
|---------------------------------|----------------------------|--------------------------|------------------------|-------------------------|
| connecting, waiting_healthy/_go | take off once healthy (1)  | hold the go on the ground| release a held go      | cancel the go           |
| taking_control, arming, takeoff | already taking off         | stop, disarm, hold the go| -                      | stop, disarm, cancel go |
|   (still on the ground)         |                            |                          |                        |                         |
| takeoff (in the air), ready,    | already flying             | stop where it is (zero   | end the operator's hold| land / return to launch |
|   swarming                      |                            |   velocity, all axes)    |                        |                         |
| hold                            | refused: send resume       | already holding          | resume (2)             | land / return to launch |
| ending, landing                 | refused                    | refused                  | refused                | switch land <-> rtl     |
| done                            | refused                    | refused                  | refused                | already landed          |
| failsafe: autopilot silent      | refused                    | hold when it answers     | cancel that            | end when it answers     |
| failsafe: a pilot has control   | refused                    | refused                  | refused                | refused (never fight)   |

(1) a go needs a reference point: its own, or [reference] in the config (else refused). Its
    hard limits are checked at once when the vehicle is healthy (refused, naming the number),
    else before taking control. (2) a failsafe hold (position, sensor) stays until it clears.
`-`: refused, nothing to do. A command not addressed to this sysid is refused with no action.
"""

from __future__ import annotations

from shiner_uav.agent.actions import (
    AIR_PHASES,
    ENDING_PHASES,
    EXIT_OK,
    GROUND_PHASES,
    OPERATOR_KINDS,
    STARTING_PHASES,
    Action,
    Log,
    Phase,
)
from shiner_uav.agent.flight_safety import FlightSafety
from shiner_uav.agent.hard_limits import position_problem
from shiner_uav.agent.health import airborne, ground_missing
from shiner_uav.core.geodesy import GeoPoint

Answer = tuple[bool, str]


class OperatorCommands(FlightSafety):
    """Lifecycle.operator and one method per command kind."""

    def operator(self, kind: str, now_s: float, reference: GeoPoint | None = None,
                 targets: object = None) -> tuple[bool, str, list[Action]]:
        """An operator's command received at now_s (monotonic); returns (accepted, detail, actions).

        targets: None (every vehicle) or a collection of sysids. reference: the go's reference
        point (the swarm frame's origin), if it carries one."""
        out: list[Action] = []
        if targets is not None and self.sysid not in targets:  # type: ignore[operator]
            return False, f"not addressed to sysid {self.sysid}", out
        if kind not in OPERATOR_KINDS:
            return False, f"unknown command {kind!r} (known: {', '.join(OPERATOR_KINDS)})", out
        if reference is not None and not isinstance(reference, GeoPoint):
            return False, "the reference point is not a GeoPoint", out
        if self.exit is not None:
            return False, f"exiting: {self.exit.reason}", out
        self._now_s = max(self._now_s, now_s)
        handler = getattr(self, f"_op_{kind}")
        accepted, detail = handler(now_s, reference, out)
        out.insert(0, Log({"event": "operator", "kind": kind, "accepted": accepted, "detail": detail,
                           "phase": self.phase.value}))
        return accepted, detail, out

    def _on_ground(self) -> bool:
        """Taking off but not off the ground yet."""
        return self.phase in STARTING_PHASES or (self.phase is Phase.TAKEOFF and not airborne(self._vehicle))

    def _not_in_control(self) -> str | None:
        if self.phase is Phase.FAILSAFE and self._failsafe_kind != "heartbeat_lost":
            who = "a pilot" if self._failsafe_kind == "pilot_mode_change" else "the autopilot's failsafe"
            return f"{who} has control (mode {self._vehicle.mode}): not overriding"
        return None

    # ------------------------------------------------------------------ go
    def _op_go(self, now_s: float, reference: GeoPoint | None, out: list[Action]) -> Answer:
        if (refusal := self._not_in_control()) is not None:
            return False, refusal
        if self.phase in GROUND_PHASES:
            if reference is None and self.reference is None:
                return False, "no reference point: set [reference] in the agent config or send one with the go"
            if reference is not None and reference != self.reference:
                self.reference, self.reference_source = reference, "go"
                out.append(Log({"event": "info", "message": f"reference point from the go: ({reference.lat_deg:.7f}, "
                                f"{reference.lon_deg:.7f}, {reference.alt_m:.1f} m)"}))
            healthy = not ground_missing(self._vehicle, now_s, self.cfg)
            if self.phase is Phase.WAITING_GO and healthy:
                problem = position_problem(self._vehicle, self.reference, self.cfg)
                if problem is not None:
                    out.append(Log({"event": "failsafe", "kind": "hard_limit", "action": "refuse", "detail": problem}))
                    return False, f"refused: {problem}"
            again = self._go_s is not None and not self._go_held
            if not again:
                self._go_s, self._go_held = now_s, False
            if self.phase is Phase.WAITING_GO and healthy:
                return True, "go already accepted: taking off" if again else "go: taking off"
            return True, f"go: taking off once healthy (waiting for {', '.join(self.waiting_for) or 'the vehicle'})"
        if self._on_ground():
            return True, "already taking off"
        if self.phase is Phase.HOLD and "operator" in self._hold:
            return False, "holding: send resume"
        if self.phase in AIR_PHASES:
            unchanged = "; reference unchanged in flight" if reference not in (None, self.reference) else ""
            return True, f"already flying ({self.phase.value}){unchanged}"
        if self.phase is Phase.FAILSAFE:
            return False, "autopilot silent: not taking off"
        return False, f"the flight is over or ending ({self.phase.value}): a go is not accepted"

    # ------------------------------------------------------------------ hold / resume
    def _op_hold(self, now_s: float, reference: GeoPoint | None, out: list[Action]) -> Answer:
        if (refusal := self._not_in_control()) is not None:
            return False, refusal
        if self.phase in GROUND_PHASES:
            if self._go_s is None:
                return True, "on the ground: nothing to hold"
            self._go_held = True
            return True, "on the ground: take-off held (resume continues it)"
        if self._on_ground():
            self._abort_on_ground(now_s, out, hold=True)
            return True, "take-off stopped on the ground (disarming); resume continues it"
        if self.phase is Phase.HOLD and "operator" in self._hold:
            return True, "already holding"
        if self.phase in AIR_PHASES:
            self._enter_hold("operator", "operator", now_s, out)
            return True, "holding: stopped where it is"
        if self.phase is Phase.FAILSAFE:
            self._hold.setdefault("operator", ("operator", now_s))
            return True, "autopilot silent: will hold when it answers"
        return False, f"not flying under control ({self.phase.value}): nothing to hold"

    def _op_resume(self, now_s: float, reference: GeoPoint | None, out: list[Action]) -> Answer:
        if (refusal := self._not_in_control()) is not None:
            return False, refusal
        if self.phase in GROUND_PHASES:
            if self._go_s is not None and self._go_held:
                self._go_held = False
                return True, "take-off resumes"
            return False, "nothing to resume on the ground: send go"
        if self.phase is Phase.HOLD and "operator" in self._hold:
            self._hold.pop("operator")
            others = [kind for kind, _ in self._hold.values()]
            if others:
                return True, f"operator hold ended; still holding for {', '.join(others)}"
            return True, f"resuming {(self._resume or Phase.READY).value}"
        if self.phase is Phase.FAILSAFE and "operator" in self._hold:
            self._hold.pop("operator")
            return True, "the hold waiting for the autopilot is cancelled"
        return False, f"not holding ({self.phase.value})"

    # ------------------------------------------------------------------ land / rtl
    def _op_land(self, now_s: float, reference: GeoPoint | None, out: list[Action]) -> Answer:
        return self._end_by_operator("land", now_s, out)

    def _op_rtl(self, now_s: float, reference: GeoPoint | None, out: list[Action]) -> Answer:
        return self._end_by_operator("rtl", now_s, out)

    def _end_by_operator(self, action: str, now_s: float, out: list[Action]) -> Answer:
        if (refusal := self._not_in_control()) is not None:
            return False, refusal
        doing = "landing" if action == "land" else "returning to launch"
        if self.phase in GROUND_PHASES:
            had = self._go_s is not None
            self._go_s, self._go_held = None, False
            return True, "on the ground: go cancelled" if had else "on the ground: nothing to end"
        if self._on_ground():
            self._abort_on_ground(now_s, out, hold=False)
            return True, "take-off cancelled on the ground (disarming)"
        if self.phase in AIR_PHASES:
            self._begin_end(action, EXIT_OK, f"operator {action}", now_s, out)
            return True, doing
        if self.phase in ENDING_PHASES:
            wanted = "LAND" if action == "land" else "RTL"
            if self._end_mode == wanted:
                return True, f"already {doing}"
            self._begin_end(action, self._exit_code_after_landing, self._end_reason or f"operator {action}", now_s, out)
            return True, f"switching to {wanted}"
        if self.phase is Phase.DONE:
            return True, "already landed"
        self._end_on_reconnect = action  # FAILSAFE, autopilot silent
        return True, f"autopilot silent: {doing} when it answers"
