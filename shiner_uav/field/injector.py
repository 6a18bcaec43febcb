"""The fault injector: plays a scenario's `[[faults.inject]]` list against the flight, sans-IO.

`poll(now_s, state)` looks at the agents' reported steps (FieldState) and the
time, and returns the injections due now, in order: each fires when its vehicle
(sysid 0: the slowest live agent) has reported `at_step`, plus `after_s`, or
`after_s` after the previous one fired. The orchestrator performs them (SIGKILL
an agent, a pilot's DO_SET_MODE or NAV_LAND over the GCS link, kill or start the
Zenoh router) and the fired list, with monitor time, unix time and step, goes
into the summary, where the expectations are judged against it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from shiner_uav.field.plan import Injection
from shiner_uav.field.records import FieldState


@dataclass(frozen=True)
class Fired:
    """One injection as it happened."""

    index: int
    action: str
    sysid: int
    mode: str
    now_s: float
    unix_s: float
    step: int | None  # the step its trigger vehicle had reported (None: timed after the previous one)


@dataclass
class FaultInjector:
    """Plays `plan` in order; see the module docstring."""

    plan: list[Injection]
    unix_offset_s: float = 0.0  # unix time minus monitor time
    fired: list[Fired] = field(default_factory=list)
    _armed_at: float | None = None  # when the next injection's trigger was met
    _armed_step: int | None = None

    @property
    def finished(self) -> bool:
        return len(self.fired) >= len(self.plan)

    def poll(self, now_s: float, state: FieldState, live: list[int]) -> list[Fired]:
        """The injections due at now_s (live: the agents still running)."""
        out: list[Fired] = []
        while not self.finished:
            j = self.plan[len(self.fired)]
            if self._armed_at is None:
                if j.at_step is None:
                    self._armed_at = self.fired[-1].now_s if self.fired else now_s
                    self._armed_step = None
                else:
                    k = self._step_of(j.sysid, state, live)
                    if k is None or k < j.at_step:
                        return out
                    self._armed_at, self._armed_step = now_s, k
            if now_s < self._armed_at + j.after_s:
                return out
            fired = Fired(len(self.fired), j.action, j.sysid, j.mode, now_s, now_s + self.unix_offset_s,
                          self._armed_step)
            self.fired.append(fired)
            out.append(fired)
            self._armed_at = self._armed_step = None
        return out

    @staticmethod
    def _step_of(sysid: int, state: FieldState, live: list[int]) -> int | None:
        """The last step `sysid` reported (sysid 0: the lowest among the live agents that have stepped)."""
        if sysid:
            last = state.tracks[sysid].last_step if sysid in state.tracks else None
            return None if last is None else last.k
        ks = [state.tracks[i].last_step.k for i in live if state.tracks[i].last_step is not None]
        return min(ks) if ks else None

    def first(self, action: str, sysid: int = 0) -> Fired | None:
        """The first fired injection of `action` (on `sysid`, if given)."""
        for f in self.fired:
            if f.action == action and (not sysid or f.sysid == sysid):
                return f
        return None
