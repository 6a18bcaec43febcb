"""The run's verdict: one named check per question, each against the threshold its scenario states.

completed  the flight ran to its end (no abort: mock death, stall, landing timeout, signal)
landed     every vehicle landed and disarmed (ground truth's last row)
failsafes  no failsafe, autopilot failsafe or setpoint timeout, or agent exit that no expectation names
neighbours mean neighbours a vehicle used per step, above the scenario's floor
converged  end median distance inside the flown simulator's envelope, or below the start by a margin
deadlines  fraction of steps late by more than a resend period
records    every flight record complete (shiner_uav.field.flightrecords)
commands   every operator command accepted by every running vehicle; held: every vehicle stopped
           after the hold (shiner_uav.field.verdict_ops)
attack...  the attack scenario's checks (shiner_uav.field.attack)
expected   every consequence the scenario's fault plan says must happen did (shiner_uav.field.expect)

Each check is {ok, value, threshold, detail}. The exit status is 0 when every
check is ok, 130 when interrupted, 1 otherwise; its reason is the first failing
check's detail. `first_failure` is the earliest thing that went wrong, with its
time: the cause to look at first.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from shiner_uav.field import plan as p
from shiner_uav.field.analysis import Convergence, Envelope
from shiner_uav.field.expect import Evidence, describe, event_unix_s, expected_event, expected_failsafe, judge
from shiner_uav.field.output import ids_text
from shiner_uav.field.records import AUTOPILOT_FAILSAFE_EVENTS, AUTOPILOT_TIMEOUT_EVENTS, FieldState, Truth

LANDED_HEIGHT_M = 0.5
"""A vehicle counts as landed when its last recorded height above the origin is below this."""


def landed_sysids(state: FieldState, truth: Truth | None) -> list[int]:
    """Vehicles landed and disarmed at the end: the truth's last row (else the mock's last arm event)."""
    armed_by_events = state.armed_sysids()
    out = []
    for i in state.sysids:
        final = truth.final_state(i) if truth is not None else None
        if final is not None:
            armed, height = final
            if not armed and height < LANDED_HEIGHT_M:
                out.append(i)
        elif state.events_of(("disarm",)) and i not in armed_by_events:
            out.append(i)
    return out


def unexpected(expect: list[p.Expectation], evidence: Evidence, killed: list[int]) -> list[dict[str, Any]]:
    """Failsafes, autopilot events and agent exits no expectation names, each {t, sysid, what, detail}."""
    out = []
    for f in evidence.state.failsafes():
        if f["source"] == "agent" and not expected_failsafe(expect, f):
            out.append({"t": f["t"], "sysid": f["sysid"], "what": "failsafe",
                        "detail": f"agent {f['sysid']} failsafe {f['kind']}"
                                  + (f" ({f['detail']})" if f.get("detail") else "") + f": {f.get('action', '')}"})
    for e in evidence.state.events_of(AUTOPILOT_FAILSAFE_EVENTS + AUTOPILOT_TIMEOUT_EVENTS):
        if not expected_event(expect, evidence, e):
            out.append({"t": event_unix_s(e), "sysid": int(e.get("sysid", 0)), "what": "autopilot",
                        "detail": f"vehicle {e.get('sysid')} autopilot {e['event']}"})
    exits = p.exit_expectations(expect)
    for t in evidence.state.tracks.values():
        code = t.process_code
        if code is None or t.sysid in killed:
            continue
        allowed = exits[t.sysid].codes if t.sysid in exits else [0]
        if code not in allowed:
            out.append({"t": t.exit_t if t.exit_t is not None else math.inf, "sysid": t.sysid, "what": "agent exit",
                        "detail": f"agent {t.sysid} exited with status {code} ({t.exit_reason or 'no reason given'})"})
    return sorted(out, key=lambda u: u["t"])


def _check(ok: bool, value: Any, threshold: Any, detail: str) -> dict[str, Any]:
    return {"ok": bool(ok), "value": value, "threshold": threshold, "detail": detail}


def checks(scenario: Any, vehicles: int, abort_reason: str, evidence: Evidence, truth: Truth | None,
           conv: Convergence, env: Envelope | None, killed: list[int],
           more: dict[str, dict[str, Any]] | None = None) -> dict[str, dict[str, Any]]:
    """Every check of CHECKS (shiner_uav.field.plan), in order; `more`: the attack's checks."""
    from shiner_uav.field.verdict_ops import commands_check, held_check

    spec = scenario.spec
    v = spec.verdict
    state = evidence.state
    out: dict[str, dict[str, Any]] = {}
    out["completed"] = _check(not abort_reason, abort_reason or "ran to the end", "no abort",
                              abort_reason or "the flight ran to its end")
    landed = landed_sysids(state, truth)
    need = math.ceil(v.landed_fraction_min * vehicles - 1e-9)
    not_landed = [i for i in state.sysids if i not in landed]
    out["landed"] = _check(len(landed) >= need, len(landed), need,
                           f"{len(landed)}/{vehicles} landed and disarmed"
                           + (f"; not: sysid {ids_text(not_landed)}" if not_landed else ""))
    bad = unexpected(spec.expect, evidence, killed)
    out["failsafes"] = _check(len(bad) <= v.unexpected_max, len(bad), v.unexpected_max,
                              "; ".join(b["detail"] for b in bad[:3]) + (f" (+{len(bad) - 3} more)" if len(bad) > 3 else "")
                              if bad else "nothing unexpected")
    neighbours = [s.neighbours for t in state.tracks.values() for s in t.steps]
    mean = float(np.mean(neighbours)) if neighbours else 0.0
    out["neighbours"] = _check(mean >= v.neighbours_mean_min, round(mean, 3), v.neighbours_mean_min,
                               f"{mean:.2f} neighbours per vehicle per step (floor {v.neighbours_mean_min:g})")
    out["converged"] = _converged(v, conv, env)
    reported = sum(len(t.steps) for t in state.tracks.values())
    misses = sum(t.deadline_misses for t in state.tracks.values())
    frac = misses / reported if reported else 0.0
    out["deadlines"] = _check(reported > 0 and frac <= v.deadline_miss_fraction_max, round(frac, 5),
                              v.deadline_miss_fraction_max, f"{misses} of {reported} steps late")
    problems = [q for r in evidence.records.values() for q in r.problems]
    out["records"] = _check(not problems, len(problems), 0,
                            "; ".join(problems[:3]) + (f" (+{len(problems) - 3} more)" if len(problems) > 3 else "")
                            if problems else f"{len(evidence.records)} records complete")
    out["commands"] = commands_check(state, spec.operator.operated)
    held = held_check(state, truth, v.hold_stop_within_s, v.hold_stop_speed_mps)
    if held is not None:
        out["held"] = held
    out.update(more or {})
    judged = judge(spec.expect, evidence)
    unmet = [f"{describe(e)}: {why}" for e, ok, why in judged if not ok]
    fails = [e for e in spec.expect if isinstance(e, p.ExpectVerdictFails)]
    for e in fails:
        wrongly_ok = [c for c in e.checks if out.get(c, {}).get("ok", True)]
        if wrongly_ok:
            unmet.append(f"verdict_fails: check(s) {', '.join(wrongly_ok)} did not fail")
    out["expected"] = _check(not unmet, len(unmet), 0, "; ".join(unmet) if unmet else
                             f"{len(judged) + len(fails)} expectation(s) met")
    out["expected"]["met"] = [{"expect": describe(e), "ok": ok, "why": why} for e, ok, why in judged]
    return out


def _converged(v: p.VerdictConfig, conv: Convergence, env: Envelope | None) -> dict[str, Any]:
    start, end = float(conv.median_distance_m[0]), float(conv.median_distance_m[-1])
    if not (math.isfinite(start) and math.isfinite(end)):
        return _check(False, None, None, "no positions to judge convergence by")
    if v.convergence == "envelope":
        if env is None:
            return _check(False, round(end, 3), None, "no simulator envelope")
        ends = env.median_distance_m[:, -1]
        lo, hi = float(np.min(ends)), float(np.max(ends))
        return _check(lo <= end <= hi, round(end, 3), [round(lo, 3), round(hi, 3)],
                      f"end median distance {end:.2f} m, flown simulator {lo:.2f}-{hi:.2f} m over {len(ends)} runs "
                      f"(start {start:.2f} m)")
    limit = start - v.convergence_margin_m
    return _check(end <= limit, round(end, 3), round(limit, 3),
                  f"end median distance {end:.2f} m, start {start:.2f} m less the margin {v.convergence_margin_m:g} m")


def exit_status(verdict: dict[str, dict[str, Any]], interrupted: bool) -> tuple[int, str]:
    """(exit status, one-line reason)."""
    failing = [(name, c) for name, c in verdict.items() if not c["ok"]]
    if interrupted:
        return 130, verdict["completed"]["detail"]
    if failing:
        name, c = failing[0]
        more = f" (also failing: {', '.join(n for n, _ in failing[1:])})" if len(failing) > 1 else ""
        return 1, f"{name}: {c['detail']}{more}"
    return 0, "ok: every check passed"


def first_failure(failures: list[Any], bad: list[dict[str, Any]], start_unix: float) -> dict[str, Any] | None:
    """The earliest thing that went wrong: the monitor's failures and the unexpected events, by time."""
    items = [{"t": f.unix_s, "sysid": f.sysid, "what": f.what, "detail": f.detail} for f in failures]
    items += [dict(b) for b in bad]
    items = [i for i in items if i["t"] is not None]
    if not items:
        return None
    first = min(items, key=lambda i: i["t"])
    t = first["t"]
    return {"t_s": round(t - start_unix, 3) if math.isfinite(t) else None, "sysid": first["sysid"],
            "what": first["what"], "detail": first["detail"]}
