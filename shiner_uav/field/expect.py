"""Judging a run against its scenario's expectations (shiner_uav.field.plan): what must have happened, and what is expected.

`Evidence` is everything the judgement reads: the folded logs and events
(FieldState), the injections as they fired, the ground station's landings and
the flight-record checks. `judge` says, per expectation, whether it was met and
why; `expected_failsafe` and `expected_event` tell the verdict which failsafes
and autopilot events the faults explain.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from shiner_uav.field import plan as p
from shiner_uav.field.flightrecords import RecordCheck
from shiner_uav.field.injector import Fired
from shiner_uav.field.records import FieldState

INFORMATIONAL_FAILSAFES = ("no_neighbours", "signal")
"""Agent failsafes that are the design working, never a failure: an isolated agent steers by light alone
(eq. 4 without neighbours), and a signal is the orchestrator asking it to land."""


@dataclass
class Evidence:
    """What a run left to judge it by."""

    state: FieldState
    steps: int
    dt_s: float
    injections: list[Fired] = field(default_factory=list)
    gcs_landed: list[int] = field(default_factory=list)
    records: dict[int, RecordCheck] = field(default_factory=dict)

    def injection(self, action: str, sysid: int = 0) -> Fired | None:
        for f in self.injections:
            if f.action == action and (not sysid or not f.sysid or f.sysid == sysid):
                return f
        return None

    def events(self, name: str, sysid: int = 0) -> list[dict[str, Any]]:
        return [e for e in self.state.events_of((name,)) if not sysid or _sysid(e) == sysid]


def _sysid(e: dict[str, Any]) -> int:
    try:
        return int(e.get("sysid", 0))
    except (TypeError, ValueError):
        return 0


def event_unix_s(e: dict[str, Any]) -> float:
    """A mock event's unix time (its own clock when the mock gave no unix time)."""
    return float(e.get("unix_s", e.get("time_s", 0.0)))


def expected_failsafe(expect: list[p.Expectation], f: dict[str, Any]) -> bool:
    """Whether an agent failsafe (source "agent") is the design working or one the expectations name."""
    if f.get("kind") in INFORMATIONAL_FAILSAFES:
        return True
    return any(isinstance(e, p.ExpectFailsafe) and _matches(e, f) for e in expect)


def _matches(e: p.ExpectFailsafe, f: dict[str, Any]) -> bool:
    return ((not e.kind or e.kind == f.get("kind")) and (not e.sysid or e.sysid == f.get("sysid"))
            and (not e.action or e.action == f.get("action")))


def expected_event(expect: list[p.Expectation], evidence: Evidence, e: dict[str, Any]) -> bool:
    """Whether a mock autopilot event (failsafe or setpoint timeout) is one the expectations name."""
    for x in expect:
        if isinstance(x, p.ExpectAutopilot) and x.event == e.get("event") and (not x.sysid or x.sysid == _sysid(e)):
            if not x.after:
                return True
            fired = evidence.injection(x.after, x.sysid)
            if fired is not None and event_unix_s(e) >= fired.unix_s - 0.5:
                return True
    return False


def judge(expect: list[p.Expectation], evidence: Evidence) -> list[tuple[p.Expectation, bool, str]]:
    """(expectation, met, why) for every expectation but verdict_fails (the verdict judges that one)."""
    out = []
    for e in expect:
        if isinstance(e, p.ExpectVerdictFails):
            continue
        judge_one = _JUDGES[type(e)]
        ok, why = judge_one(e, evidence)
        out.append((e, ok, why))
    return out


def describe(e: p.Expectation) -> str:
    """A short text of an expectation (for reports)."""
    fields = {k: v for k, v in ((f, getattr(e, f)) for f in e.__struct_fields__) if v not in ("", 0, None, [])}
    name = type(e).__struct_config__.tag
    return f"{name}(" + ", ".join(f"{k}={v}" for k, v in fields.items()) + ")"


def _vehicle(sysid: int) -> str:
    return f"vehicle {sysid}" if sysid else "any vehicle"


def _failsafe(e: p.ExpectFailsafe, ev: Evidence) -> tuple[bool, str]:
    hits = [f for f in ev.state.failsafes() if f["source"] == "agent" and _matches(e, f)]
    if hits:
        kinds = sorted({f"{f['kind']} -> {f.get('action', '')}" for f in hits})
        return True, f"{len(hits)} failsafe(s) on {_vehicle(e.sysid)}: {', '.join(kinds)}"
    what = " ".join(x for x in (e.kind, f"-> {e.action}" if e.action else "") if x)
    return not e.required, f"no failsafe {what} on {_vehicle(e.sysid)}".replace("  ", " ")


def _autopilot(e: p.ExpectAutopilot, ev: Evidence) -> tuple[bool, str]:
    hits = ev.events(e.event, e.sysid)
    if e.after:
        fired = ev.injection(e.after, e.sysid)
        if fired is None:
            return not e.required, f"the injection {e.after} never fired"
        hits = [h for h in hits if event_unix_s(h) >= fired.unix_s - 0.5]
    if hits:
        return True, f"{e.event} on {_vehicle(e.sysid)} ({len(hits)}x)"
    return not e.required, f"no {e.event} on {_vehicle(e.sysid)}" + (f" after {e.after}" if e.after else "")


def _exit(e: p.ExpectExit, ev: Evidence) -> tuple[bool, str]:
    track = ev.state.tracks.get(e.sysid)
    if track is None:
        return False, f"vehicle {e.sysid} is not in the run"
    code = track.process_code
    steps = len(track.steps)
    why = f"agent {e.sysid} exited with status {code} ({track.exit_reason or 'no reason given'}) after {steps} step(s)"
    if code not in e.codes:
        return False, why + f"; expected status {' or '.join(map(str, e.codes))}"
    if e.finishes and steps < ev.steps:
        return False, why + f"; expected all {ev.steps}"
    return True, why


def _gcs_landed(e: p.ExpectGcsLanded, ev: Evidence) -> tuple[bool, str]:
    ok = e.sysid in ev.gcs_landed
    return ok, f"the ground station {'landed' if ok else 'did not land'} vehicle {e.sysid}"


def _record_gap(e: p.ExpectRecordGap, ev: Evidence) -> tuple[bool, str]:
    rec = ev.records.get(e.sysid)
    pause = rec.longest_pause_s if rec is not None else 0.0
    return pause >= e.min_s, f"longest pause between steps of vehicle {e.sysid}: {pause:.1f} s (at least {e.min_s:g} s)"


def _arms_max(e: p.ExpectArmsMax, ev: Evidence) -> tuple[bool, str]:
    arms = len(ev.events("arm", e.sysid))
    return arms <= e.count, f"vehicle {e.sysid} armed {arms} time(s) (at most {e.count})"


def _yields(e: p.ExpectYields, ev: Evidence) -> tuple[bool, str]:
    fired = ev.injection(e.after, e.sysid)
    if fired is None:
        return False, f"the injection {e.after} never fired"
    later = [s.k for s in ev.state.tracks[e.sysid].steps if s.t > fired.unix_s + ev.dt_s + 0.5]
    if later:
        return False, f"agent {e.sysid} kept stepping after {e.after} (steps {later[0]}..{later[-1]})"
    return True, f"agent {e.sysid} stepped no more after {e.after}"


def _neighbours_back(e: p.ExpectNeighboursBack, ev: Evidence) -> tuple[bool, str]:
    fired = ev.injection(e.after)
    if fired is None:
        return False, f"the injection {e.after} never fired"
    start, end = fired.unix_s, fired.unix_s + e.within_s
    stepping = [t for t in ev.state.tracks.values() if any(s.t > end for s in t.steps)]
    if len(stepping) < 2:
        return False, f"fewer than two agents still stepping {e.within_s:g} s after {e.after}"
    deaf = [t.sysid for t in stepping if not any(start < s.t <= end and s.neighbours > 0 for s in t.steps)]
    if deaf:
        return False, f"agent(s) {', '.join(map(str, deaf))} heard no neighbour within {e.within_s:g} s of {e.after}"
    return True, f"{len(stepping)} agents heard neighbours within {e.within_s:g} s of {e.after}"


def _positions_true(e: p.ExpectPositionsTrue, ev: Evidence) -> tuple[bool, str]:
    rec = ev.records.get(e.sysid)
    if rec is None or not rec.position_error_m:
        return False, f"no recorded steps of vehicle {e.sysid} to compare with the ground truth"
    worst = rec.max_position_error_m
    if worst is None:
        return False, f"no ground truth at the steps of vehicle {e.sysid}"
    return worst <= e.tolerance_m, (f"vehicle {e.sysid}'s steps used positions at most {worst:.1f} m off the "
                                    f"ground truth (tolerance {e.tolerance_m:g} m)")


def _uses_neighbours(e: p.ExpectUsesNeighbours, ev: Evidence) -> tuple[bool, str]:
    steps = ev.state.tracks[e.sysid].steps
    mean = float(np.mean([s.neighbours for s in steps])) if steps else 0.0
    return mean >= e.min_mean, f"agent {e.sysid} used {mean:.1f} neighbours per step (at least {e.min_mean:g})"


def _fault_hit(e: p.ExpectFaultHit, ev: Evidence) -> tuple[bool, str]:
    starts = [x for x in ev.events("fault_start", e.sysid) if x.get("kind") == e.kind]
    if not starts:
        return False, f"the mock never started the {e.kind} fault on {_vehicle(e.sysid)}"
    times = [s.t for s in ev.state.tracks[e.sysid].steps] if e.sysid else [
        s.t for t in ev.state.tracks.values() for s in t.steps]
    if not times:
        return False, f"{e.kind} began but {_vehicle(e.sysid)} never stepped"
    at = event_unix_s(starts[0])
    ok = min(times) <= at <= max(times) + ev.dt_s
    return ok, (f"{e.kind} began {at - min(times):+.1f} s after the first step of {_vehicle(e.sysid)}"
                + ("" if ok else " (outside its swarming: the fault missed the flight)"))


_JUDGES: dict[type, Any] = {
    p.ExpectFailsafe: _failsafe, p.ExpectAutopilot: _autopilot, p.ExpectExit: _exit,
    p.ExpectGcsLanded: _gcs_landed, p.ExpectRecordGap: _record_gap, p.ExpectArmsMax: _arms_max,
    p.ExpectYields: _yields, p.ExpectNeighboursBack: _neighbours_back, p.ExpectPositionsTrue: _positions_true,
    p.ExpectUsesNeighbours: _uses_neighbours, p.ExpectFaultHit: _fault_hit,
}
