"""summary.json: the run's figures, its verdict per check, its first failure, and the exit status."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from shiner_uav.field.analysis import Convergence, Envelope, envelope_check, percentiles
from shiner_uav.field.expect import Evidence
from shiner_uav.field.flightrecords import check_record
from shiner_uav.field.orchestrator import FieldOptions, RunResult
from shiner_uav.field.records import Truth
from shiner_uav.field.scenario import Scenario
from shiner_uav.field.verdict import checks, exit_status, first_failure, landed_sysids, unexpected


def build_summary(scenario: Scenario, opts: FieldOptions, result: RunResult, truth: Truth | None,
                  conv: Convergence, env: Envelope | None) -> dict[str, Any]:
    """Everything summary.json holds; "verdict" judges the run, "exit_code" and "exit_reason" follow from it."""
    spec = scenario.spec
    state = result.state
    landed = landed_sysids(state, truth)
    exits = spec.exits()
    records = {
        i: check_record(i, d, state, truth, opts.steps, may_stop_early=(i in exits and not exits[i].finishes)
                        or i in result.killed, tolerance_m=spec.verdict.record_position_tolerance_m,
                        truth_gap_max_s=spec.verdict.truth_gap_max_s, killed=i in result.killed)
        for i, d in result.record_dirs.items()
    }
    evidence = Evidence(state=state, steps=opts.steps, dt_s=spec.rule.dt_s, injections=result.injections,
                        gcs_landed=result.gcs_landed, records=records)
    bad = unexpected(spec.expect, evidence, result.killed)
    attack_checks, attack = None, None
    if spec.attack is not None:
        from shiner_uav.field.attack import judge, load_attack

        attack_checks, attack = judge(spec.attack, load_attack(opts.out / "attack.json"), state, truth,
                                      result.record_dirs, spec.rule.dt_s, tls=opts.tls)
        attack["secure"] = result.security.get("secure", False)
    verdict = checks(scenario, opts.vehicles, result.abort_reason, evidence, truth, conv, env, result.killed,
                     attack_checks)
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
        "zenoh": result.zenoh,
        "landed": len(landed),
        "not_landed": [i for i in state.sysids if i not in landed],
        "failsafes": state.failsafes(),
        "unexpected": bad,
        "guided_timeouts": len(state.guided_timeouts()),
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
        "operator": spec.operator.mode,
        "commands": state.commands,
        "security": result.security,
        "attack": attack,
        "killed_agents": result.killed,
        "gcs_landed": result.gcs_landed,
        "injections": [dataclasses.asdict(f) for f in result.injections],
        "failures": [dataclasses.asdict(f) for f in result.failures],
        "records": {str(i): {"record_steps": r.record_steps, "log_steps": r.log_steps,
                             "longest_pause_s": round(r.longest_pause_s, 3),
                             "max_position_error_m": r.max_position_error_m, "problems": r.problems}
                    for i, r in records.items()},
        "notes": state.notes,
        "timings_s": result.timings,
        "real_time_s": opts.steps * spec.rule.dt_s,
        "resources": result.resources,
        "sim_envelope": envelope_check(conv, env, spec.rule.radius_m) if env is not None else None,
        "darkest_ne_m": [float(v) for v in np.asarray(scenario.field.darkest_ne_m)],
    }
    if "swarm_start_s" in result.timings and "swarm_end_s" in result.timings:
        summary["swarm_wall_s"] = result.timings["swarm_end_s"] - result.timings["swarm_start_s"]
    summary["verdict"] = verdict
    summary["first_failure"] = first_failure(result.failures, bad, state.started_unix)
    code, reason = exit_status(verdict, result.interrupted)
    if code and summary["first_failure"] and summary["first_failure"]["detail"] not in reason:
        reason += f"; first failure: {summary['first_failure']['detail']}"
    summary["exit_code"] = code
    summary["exit_reason"] = reason
    return summary
