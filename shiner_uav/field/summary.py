"""The run's verdict: summary.json's content and the exit status with its one-line reason."""

from __future__ import annotations

from typing import Any

import numpy as np

from shiner_uav.field.analysis import Convergence, Envelope, envelope_check, percentiles
from shiner_uav.field.orchestrator import FieldOptions, RunResult, ids_text as _ids
from shiner_uav.field.records import FieldState, Truth
from shiner_uav.field.scenario import Scenario

INFORMATIONAL_FAILSAFES = ("no_neighbours",)
"""Agent failsafes that are the rule working as designed (an isolated agent steers by light alone, eq. 4
without neighbours): listed in the summary, never a reason to fail the run."""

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


def unexpected(scenario: Scenario, state: FieldState) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """(unexpected failsafes, unexpected guided timeouts) given the scenario's fault plan."""
    plan = scenario.spec.faults
    bad_failsafes = []
    for f in state.failsafes():
        if f["source"] == "agent" and f["kind"] in INFORMATIONAL_FAILSAFES:
            continue
        if not plan.failsafe_expected(int(f["sysid"]), f["kind"]):
            bad_failsafes.append(f)
    bad_timeouts = [e for e in state.guided_timeouts() if not plan.guided_timeouts_expected(int(e.get("sysid", 0)))]
    return bad_failsafes, bad_timeouts


def build_summary(scenario: Scenario, opts: FieldOptions, result: RunResult, truth: Truth | None,
                  conv: Convergence, env: Envelope | None) -> dict[str, Any]:
    """Everything summary.json holds; "exit_code" and "exit_reason" decide the run."""
    spec = scenario.spec
    state = result.state
    landed = landed_sysids(state, truth)
    bad_failsafes, bad_timeouts = unexpected(scenario, state)
    tracks = state.tracks.values()
    steps_reported = sum(len(t.steps) for t in tracks)
    misses = sum(t.deadline_misses for t in tracks)
    ages = [a for t in tracks for a in t.neighbour_ages_s]
    neighbours = [s.neighbours for t in tracks for s in t.steps]
    radii = list(spec.radii_m) or [spec.rule.radius_m]
    if spec.rule.radius_m not in radii:
        radii.append(spec.rule.radius_m)
    summary: dict[str, Any] = {
        "scenario": scenario.name,
        "vehicles": opts.vehicles,
        "steps": opts.steps,
        "dt_s": spec.rule.dt_s,
        "seed": opts.seed,
        "autopilot": opts.autopilot,
        "backend": opts.backend,
        "mock_processes": len(result.mock_codes),
        "zenoh": opts.zenoh,
        "landed": len(landed),
        "not_landed": [i for i in state.sysids if i not in landed],
        "failsafes": state.failsafes(),
        "unexpected_failsafes": len(bad_failsafes),
        "guided_timeouts": len(state.guided_timeouts()),
        "unexpected_guided_timeouts": len(bad_timeouts),
        "step_deadline_misses": misses,
        "steps_reported": steps_reported,
        "deadline_miss_fraction": misses / steps_reported if steps_reported else None,
        "median_distance_start_m": float(conv.median_distance_m[0]),
        "median_distance_end_m": float(conv.median_distance_m[-1]),
        "fraction_within_start": {k: float(v[0]) for k, v in conv.fraction_within.items()},
        "fraction_within": {k: float(v[-1]) for k, v in conv.fraction_within.items()},
        "positions_source": conv.source,
        "neighbours_mean": float(np.mean(neighbours)) if neighbours else None,
        "neighbour_age_s": percentiles(ages),
        "compute_s": percentiles([s.compute_s for t in tracks for s in t.steps]),
        "agents": {
            str(t.sysid): {"exit_code": t.process_code, "reason": t.exit_reason, "steps": len(t.steps),
                           "deadline_misses": t.deadline_misses, "last_phase": t.phase}
            for t in tracks
        },
        "killed_agents": result.killed,
        "gcs_landed": result.gcs_landed,
        "notes": state.notes,
        "timings_s": result.timings,
        "real_time_s": opts.steps * spec.rule.dt_s,
        "resources": result.resources,
        "sim_envelope": envelope_check(conv, env, spec.rule.radius_m) if env is not None else None,
        "darkest_ne_m": [float(v) for v in np.asarray(scenario.field.darkest_ne_m)],
    }
    if "swarm_start_s" in result.timings and "swarm_end_s" in result.timings:
        summary["swarm_wall_s"] = result.timings["swarm_end_s"] - result.timings["swarm_start_s"]
    code, reason = verdict(scenario, opts, result, summary, bad_failsafes, bad_timeouts)
    summary["exit_code"] = code
    summary["exit_reason"] = reason
    return summary


def verdict(scenario: Scenario, opts: FieldOptions, result: RunResult, summary: dict[str, Any],
            bad_failsafes: list[dict[str, Any]], bad_timeouts: list[dict[str, Any]]) -> tuple[int, str]:
    """(exit status, one-line reason): 0 only if all landed and nothing unexpected happened."""
    plan = scenario.spec.faults
    if result.interrupted:
        return 130, result.abort_reason or "interrupted"
    if result.abort_reason:
        return 1, result.abort_reason
    if summary["not_landed"]:
        return 1, f"{len(summary['not_landed'])} vehicle(s) not landed and disarmed: sysid {_ids(summary['not_landed'])}"
    if bad_failsafes:
        f = bad_failsafes[0]
        more = f" (+{len(bad_failsafes) - 1} more)" if len(bad_failsafes) > 1 else ""
        return 1, f"unexpected failsafe: sysid {f['sysid']} {f['source']} {f['kind']}{more}"
    if bad_timeouts:
        return 1, f"{len(bad_timeouts)} unexpected guided timeout(s): sysid {_ids(sorted({int(e['sysid']) for e in bad_timeouts}))}"
    for sysid, a in summary["agents"].items():
        i = int(sysid)
        if plan.exempt(i):
            continue
        if a["exit_code"] != 0:
            return 1, f"agent {sysid} exited with status {a['exit_code']} ({a['reason'] or 'no reason given'})"
        if a["steps"] < opts.steps:
            return 1, f"agent {sysid} reported {a['steps']} of {opts.steps} steps"
    if any(m not in (0, None) for m in result.mock_codes):
        return 1, f"mock-vehicle exited with status {[m for m in result.mock_codes if m not in (0, None)][0]}"
    return 0, (f"ok: {summary['landed']}/{summary['vehicles']} landed, median distance "
               f"{summary['median_distance_start_m']:.1f} -> {summary['median_distance_end_m']:.1f} m")
