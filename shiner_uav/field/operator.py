"""The field test's operator: which swarm command to send when, and what came back. Sans-IO.

The orchestrator is a ground station like `shiner-uav swarm` (the same GroundStation and
`send_command`, shiner_uav.ground.commands); this module only decides, on what the agents'
logs say and the time, as an operator watching the swarm would:

- ``go`` (with the scenario's reference point) once every running agent says it waits for the
  go on the ground (phase waiting_go), plus `go_after_s`;
- the scenario's planned commands (`[[operator.commands]]`, e.g. hold then resume): each when
  the slowest stepping agent has reported `at_step`, plus `after_s`, or `after_s` after the
  previous one was sent;
- ``land`` once every stepping agent has reported its T-th step (k = T - 1). An agent that fell
  behind (a hold of its own keeps its step count) is waited for, up to `late_steps` steps of the
  leader beyond T: then the swarm lands without it having finished (its record says so).

Decided: `land` ends the flight, not the agents' own step count. Each agent still gets a run
length as a backstop (`backstop_s`: the flight's own length and then some), so a vehicle whose
land never arrives still ends its flight by itself. A command's outcome (send time, every
vehicle's answer: accepted or refused with its reason and phase, the delay; or silence) is kept
in `records`, for summary.json and the report.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import msgspec

from shiner_uav.field.records import END_PHASES, FieldState

WAITING_GO = "waiting_go"


class PlannedCommand(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A command of the scenario's plan: `kind` when the slowest stepping agent reported `at_step`,
    plus `after_s`; without `at_step`, `after_s` after the previous command was sent."""

    kind: Literal["hold", "resume"]
    at_step: int | None = None
    after_s: float = 0.0

    def __post_init__(self) -> None:
        if self.at_step is not None and self.at_step < 0:
            raise ValueError(f"`at_step` must be >= 0, got {self.at_step}")
        if not (math.isfinite(self.after_s) and self.after_s >= 0):
            raise ValueError(f"`after_s` must be >= 0, got {self.after_s}")


class OperatorSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """`[operator]` of a scenario: how the swarm is started and ended.

    mode "operator": agents wait on the ground (`--go operator`) for the orchestrator's go, and
    land on its land after `steps` steps; "none": agents take off on their own (`--go now`) and
    end after `--steps` (a bench run without an operator, e.g. a scenario whose bus is dead).
    timeout_s / resend_s: each command is resent every resend_s until every running agent
    answered, for at most timeout_s. go_after_s: wait this long after every agent waits for the
    go. late_steps: how far beyond T the leading agent may get while the land waits for the
    slowest. reference "go": the agents are configured without a reference point and the go
    brings it (the operator's path of issue 9); "config": the agents' config has it too (they
    know their swarm-frame position, and publish it, while they wait on the ground).
    """

    mode: Literal["operator", "none"] = "operator"
    reference: Literal["go", "config"] = "go"
    timeout_s: float = 10.0
    resend_s: float = 0.5
    go_after_s: float = 0.0
    late_steps: int = 20
    commands: list[PlannedCommand] = []

    def __post_init__(self) -> None:
        for name in ("timeout_s", "resend_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"`{name}` must be > 0, got {value}")
        if not (math.isfinite(self.go_after_s) and self.go_after_s >= 0):
            raise ValueError(f"`go_after_s` must be >= 0, got {self.go_after_s}")
        if self.late_steps < 0:
            raise ValueError(f"`late_steps` must be >= 0, got {self.late_steps}")
        if self.commands and self.commands[0].at_step is None:
            raise ValueError("the first `[[operator.commands]]` needs `at_step`")
        if self.mode == "none" and self.commands:
            raise ValueError("`[[operator.commands]]` need mode = \"operator\" (someone has to send them)")

    @property
    def operated(self) -> bool:
        return self.mode == "operator"

    def backstop_s(self, steps: int, dt_s: float) -> float:
        """The agents' own run length (their --duration): T steps, the late steps and 30 s more."""
        return (steps + self.late_steps) * dt_s + 30.0


@dataclass(frozen=True)
class SendCommand:
    """Send swarm command `kind` to every vehicle; `expected`: who must answer."""

    kind: str
    expected: tuple[int, ...]
    reference: tuple[float, float, float] | None
    reason: str


@dataclass
class GroundOperator:
    """Decides the commands of one run (see the module docstring)."""

    settings: OperatorSettings
    steps: int
    reference: tuple[float, float, float]
    records: list[dict[str, Any]] = field(default_factory=list)  # one per command, when its answers are in
    sent: list[tuple[str, float]] = field(default_factory=list)  # (kind, monitor time) in send order
    _all_waiting_s: float | None = None
    _plan_next: int = 0
    _armed_at: float | None = None

    # ------------------------------------------------------------------ go
    def go(self, now_s: float, state: FieldState, live: list[int]) -> SendCommand | None:
        """The go, once every running agent waits for it (and go_after_s passed); else None."""
        if self.sent_at("go") is not None or not live:
            return None
        if not all(state.tracks[i].phase == WAITING_GO for i in live):
            self._all_waiting_s = None
            return None
        if self._all_waiting_s is None:
            self._all_waiting_s = now_s
        if now_s < self._all_waiting_s + self.settings.go_after_s:
            return None
        return self._send("go", now_s, live, "every agent waits for the go on the ground", self.reference)

    def waiting(self, state: FieldState, live: list[int]) -> list[int]:
        """Running agents that say they wait for the go."""
        return [i for i in live if state.tracks[i].phase == WAITING_GO]

    def go_partial(self, now_s: float, state: FieldState, live: list[int], why: str) -> SendCommand | None:
        """The go to the agents that wait for it, the others given up (a take-off timeout)."""
        if self.sent_at("go") is not None:
            return None
        ready = self.waiting(state, live)
        return self._send("go", now_s, ready, why, self.reference) if ready else None

    # ------------------------------------------------------------------ in the air
    def poll(self, now_s: float, state: FieldState, live: list[int]) -> list[SendCommand]:
        """The planned commands and the land due now (once the go was sent)."""
        out: list[SendCommand] = []
        if self.sent_at("go") is None or self.sent_at("land") is not None:
            return out
        stepping = [i for i in live if state.tracks[i].phase not in END_PHASES and state.tracks[i].steps]
        ks = [state.tracks[i].steps[-1].k for i in stepping]
        plan = self.settings.commands
        while self._plan_next < len(plan):
            c = plan[self._plan_next]
            if self._armed_at is None:
                if c.at_step is None:
                    self._armed_at = self.sent[-1][1]
                elif ks and min(ks) >= c.at_step:
                    self._armed_at = now_s
                else:
                    break
            if now_s < self._armed_at + c.after_s:
                break
            why = (f"plan: at step {c.at_step}" if c.at_step is not None else "plan") + (
                f" + {c.after_s:g} s" if c.after_s else "")
            out.append(self._send(c.kind, now_s, live, why, None))
            self._plan_next += 1
            self._armed_at = None
        if ks and self._plan_next >= len(plan):
            last = self.steps - 1
            if min(ks) >= last:
                out.append(self._send("land", now_s, live, f"every stepping agent reported step {last}", None))
            elif max(ks) >= last + self.settings.late_steps:
                slow = [i for i, k in zip(stepping, ks) if k < last]
                out.append(self._send("land", now_s, live, f"the leader is {self.settings.late_steps} steps beyond "
                                      f"{self.steps}; not finished: sysid {', '.join(map(str, slow))}", None))
        return out

    @property
    def plan_done(self) -> bool:
        return self._plan_next >= len(self.settings.commands)

    # ------------------------------------------------------------------ bookkeeping
    def _send(self, kind: str, now_s: float, live: list[int], reason: str,
              reference: tuple[float, float, float] | None) -> SendCommand:
        self.sent.append((kind, now_s))
        return SendCommand(kind, tuple(sorted(live)), reference, reason)

    def sent_at(self, kind: str) -> float | None:
        """Monitor time the first `kind` was sent (None: never)."""
        return next((t for k, t in self.sent if k == kind), None)

    def done(self, d: SendCommand, sent_s: float, outcome: dict[str, Any], exited: dict[int, float]) -> dict[str, Any]:
        """Keep a command's outcome (`outcome`: CommandOutcome.to_json() of shiner_uav.ground.commands);
        `sent_s`: when it was sent, seconds after the run's start; `exited`: agents that ended by now,
        with when (same time base; a silent one that was gone is not a refusal)."""
        record = {"kind": d.kind, "reason": d.reason, "sent_s": round(sent_s, 3), **outcome}
        silent = list(outcome.get("silent", []))
        record["gone"] = [i for i in silent if i in exited and exited[i] <= sent_s + self.settings.timeout_s]
        record["silent_running"] = [i for i in silent if i not in record["gone"]]
        self.records.append(record)
        return record


def command_line(record: dict[str, Any]) -> str:
    """A one-line account of a command's outcome (for notes and the progress)."""
    acks = record.get("acks", {})
    delays = [a["after_s"] for a in acks.values()]
    worst = f", slowest answer {max(delays):.2f} s" if delays else ""
    parts = [f"{len(record.get('accepted', []))}/{len(record.get('expected', []))} accepted{worst}"]
    if record.get("refused"):
        parts.append("REFUSED by " + ", ".join(f"{s} ({acks[str(s)]['detail']})" for s in record["refused"]))
    if record.get("silent_running"):
        parts.append("no answer from " + ", ".join(map(str, record["silent_running"])))
    if record.get("gone"):
        parts.append("gone: " + ", ".join(map(str, record["gone"])))
    return (f"operator: {record['kind']} at t = {record['sent_s']:.1f} s ({record['reason']}), "
            f"sent {record.get('sends', 0)}x: " + "; ".join(parts))
