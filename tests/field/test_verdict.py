"""The verdict's checks, the expectations and the record completeness, from synthetic runs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from shiner_uav.field import plan as p
from shiner_uav.field.analysis import Convergence, Envelope
from shiner_uav.field.expect import Evidence, judge
from shiner_uav.field.flightrecords import check_record
from shiner_uav.field.injector import Fired
from shiner_uav.field.monitor import Failure
from shiner_uav.field.records import FieldState, load_truth
from shiner_uav.field.scenario import load_scenario
from shiner_uav.field.verdict import checks, exit_status, first_failure, unexpected

U0 = 1_700_000_000.0


def run(tmp_path: Path, steps: int = 5, n: int = 2, skip: dict[int, int] | None = None, short: dict[int, int] | None = None,
        offset_m: float = 0.0, neighbours: int = 2) -> tuple[FieldState, dict[int, Path], Path]:
    """n vehicles stepping once a second along north from (10 i, 0): logs, flight records and ground truth."""
    state = FieldState(sysids=list(range(1, n + 1)), steps=steps)
    dirs: dict[int, Path] = {}
    rows = ["time_s,sysid,north_m,east_m,down_m,vn_mps,ve_mps,vd_mps,mode,armed,brightness"]
    for i in state.sysids:
        d = tmp_path / str(i)
        d.mkdir(parents=True, exist_ok=True)
        dirs[i] = d
        lines = [json.dumps({"type": "header", "sysid": i})]
        for k in range((short or {}).get(i, steps)):
            t = U0 + 10 + k
            state.agent_line(i, json.dumps({"t": t, "event": "step", "k": k, "north_m": 10.0 * i + k, "east_m": 0.0,
                                            "neighbours": neighbours}))
            if (skip or {}).get(i) == k:
                continue
            lines.append(json.dumps({"type": "step", "k": k, "t_s": 100.0 + k,
                                     "own": {"north_m": 10.0 * i + k + offset_m, "east_m": 0.0,
                                             "position_time_s": 100.0 + k}}))
        (d / f"sysid-{i}.jsonl").write_text("\n".join(lines) + "\n")
        for j in range(0, (steps + 12) * 10):
            tu = U0 + j / 10
            north = 10.0 * i + max(0.0, tu - U0 - 10)
            rows.append(f"{tu:.2f},{i},{north:.3f},0,-5,0,0,0,GUIDED,1,0")
        state.tracks[i].process_code = 0
    truth = tmp_path / "truth.csv"
    truth.write_text("\n".join(rows) + "\n")
    return state, dirs, truth


def records(state: FieldState, dirs: dict[int, Path], truth: Path, steps: int, **kw: object) -> dict:
    t = load_truth([truth])
    return {i: check_record(i, d, state, t, steps, may_stop_early=bool(kw.get("early")), tolerance_m=3.0,
                            truth_gap_max_s=1.0, killed=bool(kw.get("killed"))) for i, d in dirs.items()}


def test_a_complete_record_has_no_problem(tmp_path: Path) -> None:
    state, dirs, truth = run(tmp_path)
    recs = records(state, dirs, truth, 5)
    assert [r.problems for r in recs.values()] == [[], []]
    assert recs[1].max_position_error_m == pytest.approx(0.0, abs=1e-6)
    assert recs[1].longest_pause_s == pytest.approx(1.0)


def test_a_step_lost_between_log_and_record_is_found(tmp_path: Path) -> None:
    state, dirs, truth = run(tmp_path, skip={2: 3})
    problems = records(state, dirs, truth, 5)[2].problems
    assert any("misses step(s) 3" in q for q in problems)
    assert any("log and record disagree (log only: 3" in q for q in problems)


def test_a_killed_agent_may_lose_only_its_last_record_line(tmp_path: Path) -> None:
    state, dirs, truth = run(tmp_path, skip={1: 4})
    assert records(state, dirs, truth, 5, killed=True, early=True)[1].problems == []
    state, dirs, truth = run(tmp_path / "b", skip={1: 2})
    assert records(state, dirs, truth, 5, killed=True, early=True)[1].problems


def test_too_few_steps_unless_the_vehicle_may_stop_early(tmp_path: Path) -> None:
    state, dirs, truth = run(tmp_path, short={2: 3})
    assert any("3 of 5 steps" in q for q in records(state, dirs, truth, 5)[2].problems)
    assert records(state, dirs, truth, 5, early=True)[2].problems == []


def test_a_step_from_a_position_far_from_the_truth_is_found(tmp_path: Path) -> None:
    state, dirs, truth = run(tmp_path, offset_m=5.0)
    rec = records(state, dirs, truth, 5)[1]
    assert rec.max_position_error_m == pytest.approx(5.0, abs=0.01)
    assert any("more than 3 m off the ground truth" in q for q in rec.problems)


def test_a_gap_in_the_ground_truth_is_found(tmp_path: Path) -> None:
    state, dirs, truth = run(tmp_path)
    text = [r for r in truth.read_text().splitlines() if not (r.split(",")[0][:1].isdigit()
                                                                and U0 + 11.5 < float(r.split(",")[0]) < U0 + 13.5)]
    truth.write_text("\n".join(text) + "\n")
    assert any("ground truth gap of 2.0 s" in q for q in records(state, dirs, truth, 5)[1].problems)


def evidence(state: FieldState, steps: int = 5, **kw: object) -> Evidence:
    return Evidence(state=state, steps=steps, dt_s=1.0, **kw)  # type: ignore[arg-type]


def test_expectations_are_met_or_not_with_a_reason(tmp_path: Path) -> None:
    state, dirs, truth = run(tmp_path, n=3)
    state.agent_line(2, json.dumps({"t": U0 + 12.5, "event": "failsafe", "kind": "position_stale", "action": "hold"}))
    state.mock_line(json.dumps({"unix_s": U0 + 13, "sysid": 2, "event": "guided_timeout"}))
    state.mock_line(json.dumps({"unix_s": U0 + 11.5, "sysid": 2, "event": "fault_start", "kind": "link_outage"}))
    for _ in range(2):
        state.mock_line(json.dumps({"unix_s": U0, "sysid": 3, "event": "arm"}))
    kill = Fired(0, "agent_kill", 2, "", 0.0, U0 + 12.0, 2)
    ev = evidence(state, injections=[kill], gcs_landed=[2], records=records(state, dirs, truth, 5))
    expect = [
        p.ExpectFailsafe(sysid=2, action="hold"), p.ExpectFailsafe(sysid=1, kind="heartbeat_lost"),
        p.ExpectFailsafe(sysid=1, kind="heartbeat_lost", required=False),
        p.ExpectAutopilot(sysid=2, event="guided_timeout", after="agent_kill"),
        p.ExpectAutopilot(sysid=1, event="guided_timeout"),
        p.ExpectExit(sysid=1, codes=[0], finishes=True), p.ExpectExit(sysid=2, codes=[4]),
        p.ExpectGcsLanded(sysid=2), p.ExpectGcsLanded(sysid=1),
        p.ExpectRecordGap(sysid=1, min_s=0.5), p.ExpectRecordGap(sysid=1, min_s=2.0),
        p.ExpectArmsMax(sysid=1), p.ExpectArmsMax(sysid=3, count=1),
        p.ExpectYields(sysid=2, after="agent_kill"),
        p.ExpectPositionsTrue(sysid=1, tolerance_m=1.0),
        p.ExpectUsesNeighbours(sysid=1, min_mean=2.0), p.ExpectUsesNeighbours(sysid=1, min_mean=2.5),
        p.ExpectFaultHit(sysid=2, kind="link_outage"), p.ExpectFaultHit(sysid=2, kind="gps_loss"),
    ]
    got = [(ok, why) for _, ok, why in judge(expect, ev)]
    assert [ok for ok, _ in got] == [True, False, True, True, False, True, False, True, False, True, False,
                                     True, False, False, True, True, False, True, False]
    assert "agent 2 exited with status 0" in got[6][1] and "expected status 4" in got[6][1]
    assert "kept stepping after agent_kill (steps 4..4)" in got[13][1]
    assert "never started the gps_loss fault" in got[18][1]


def test_a_fault_hits_the_flight_when_its_window_overlaps_the_swarming(tmp_path: Path) -> None:
    state, _, _ = run(tmp_path, n=2)
    state.mock_line(json.dumps({"unix_s": U0 + 1.0, "sysid": 1, "event": "fault_start", "kind": "sensor_stuck"}))
    state.mock_line(json.dumps({"unix_s": U0 + 2.0, "sysid": 2, "event": "fault_start", "kind": "sensor_stuck"}))
    state.mock_line(json.dumps({"unix_s": U0 + 3.0, "sysid": 2, "event": "fault_end", "kind": "sensor_stuck"}))
    got = judge([p.ExpectFaultHit(sysid=1, kind="sensor_stuck"), p.ExpectFaultHit(sysid=2, kind="sensor_stuck")],
                evidence(state))
    (_, ok1, why1), (_, ok2, why2) = got
    assert ok1 and "before the first step of vehicle 1, and was still on" in why1  # still on: it hit
    assert not ok2 and "was over by then" in why2 and "missed the flight" in why2


def test_neighbours_come_back_after_the_router_restart_or_not(tmp_path: Path) -> None:
    state, _, _ = run(tmp_path, steps=10, neighbours=0)
    for i in (1, 2):
        state.tracks[i].steps[6].neighbours = 2
    start = Fired(1, "router_start", 0, "", 0.0, U0 + 14.5, None)
    e = p.ExpectNeighboursBack(after="router_start", within_s=3.0)
    assert judge([e], evidence(state, 10, injections=[start]))[0][1]
    state.tracks[2].steps[6].neighbours = 0
    ok, why = judge([e], evidence(state, 10, injections=[start]))[0][1:]
    assert not ok and "agent(s) 2 heard no neighbour" in why


def test_unexpected_are_what_no_expectation_names_in_time_order(tmp_path: Path) -> None:
    state, _, _ = run(tmp_path)
    state.agent_line(1, json.dumps({"t": U0 + 14, "event": "failsafe", "kind": "heartbeat_lost", "action": "x"}))
    state.agent_line(2, json.dumps({"t": U0 + 12, "event": "failsafe", "kind": "no_neighbours", "action": "y"}))
    state.agent_line(2, json.dumps({"t": U0 + 13, "event": "failsafe", "kind": "signal", "action": "land"}))
    state.mock_line(json.dumps({"unix_s": U0 + 11, "sysid": 2, "event": "guided_timeout"}))
    state.tracks[2].process_code = 4
    bad = unexpected([], evidence(state), killed=[])
    assert [b["what"] for b in bad] == ["autopilot", "failsafe", "agent exit"]
    assert unexpected([p.ExpectAutopilot(sysid=2, event="guided_timeout"), p.ExpectFailsafe(kind="heartbeat_lost"),
                       p.ExpectExit(sysid=2, codes=[4])], evidence(state), killed=[]) == []
    assert [b["what"] for b in unexpected([], evidence(state), killed=[2])] == ["autopilot", "failsafe"]


def conv(start: float, end: float) -> Convergence:
    return Convergence(positions_m=np.zeros((3, 2, 2)), median_distance_m=np.array([start, (start + end) / 2, end]),
                       fraction_within={}, source="truth")


def test_every_check_states_its_value_and_threshold(tmp_path: Path) -> None:
    sc = load_scenario("faults/_base")
    state, dirs, truth = run(tmp_path, steps=30)
    ev = evidence(state, 30, records=records(state, dirs, truth, 30))
    v = checks(sc, 2, "", ev, None, conv(10.0, 4.0), None, [])
    # "held" only after a hold, the attack checks only in an attack scenario
    assert list(v) == [c for c in p.CHECKS if c != "held" and not c.startswith("attack")]
    assert v["commands"]["ok"] is False and "no go" in v["commands"]["detail"]  # an operated scenario, no go
    assert v["neighbours"] == {"ok": True, "value": 2.0, "threshold": 1.5, "detail": v["neighbours"]["detail"]}
    assert v["converged"]["ok"] and v["converged"]["threshold"] == 8.0
    assert not checks(sc, 2, "", ev, None, conv(10.0, 8.5), None, [])["converged"]["ok"]
    assert v["landed"]["ok"] is False and v["landed"]["threshold"] == 2  # no truth, no disarm: not landed
    assert exit_status(v, False)[0] == 1 and exit_status(v, False)[1].startswith("landed:")
    v2 = checks(sc, 2, "swarm stalled", ev, None, conv(10.0, 4.0), None, [])
    assert not v2["completed"]["ok"] and exit_status(v2, True) == (130, "swarm stalled")


def test_an_envelope_check_is_inside_the_flown_simulators_min_max(tmp_path: Path) -> None:
    sc = load_scenario("quick")
    assert sc.spec.verdict.convergence == "envelope"
    state, _, _ = run(tmp_path)
    ends = np.array([[9.0, 5.0, 3.0], [9.0, 6.0, 4.5]])
    env = Envelope(seeds=[3, 4], median_distance_m=ends, fraction_within={}, twin_median_distance_m=ends[0],
                   twin_history_m=np.zeros((3, 2, 2)))
    assert checks(sc, 2, "", evidence(state), None, conv(9.0, 4.0), env, [])["converged"]["ok"]
    bad = checks(sc, 2, "", evidence(state), None, conv(9.0, 2.0), env, [])["converged"]
    assert not bad["ok"] and bad["threshold"] == [3.0, 4.5]


def test_a_dead_bus_must_fail_the_neighbours_check(tmp_path: Path) -> None:
    sc = load_scenario("faults/zenoh-dead")
    for heard, expected_ok in ((0, True), (3, False)):
        state, dirs, truth = run(tmp_path / str(heard), steps=30, neighbours=heard)
        ev = evidence(state, 30, records=records(state, dirs, truth, 30))
        v = checks(sc, 2, "", ev, None, conv(10.0, 4.0), None, [])
        assert v["neighbours"]["ok"] is not expected_ok
        assert v["expected"]["ok"] is expected_ok
        if not expected_ok:
            assert "neighbours did not fail" in v["expected"]["detail"]


def test_first_failure_is_the_earliest_cause() -> None:
    failures = [Failure(now_s=5.0, unix_s=U0 + 40, sysid=0, what="stall", detail="swarm stalled")]
    bad = [{"t": U0 + 12.5, "sysid": 41, "what": "agent exit", "detail": "agent 41 exited with status 1 (arm failed)"},
           {"t": U0 + 30, "sysid": 2, "what": "failsafe", "detail": "x"}]
    first = first_failure(failures, bad, U0)
    assert first == {"t_s": 12.5, "sysid": 41, "what": "agent exit", "detail": "agent 41 exited with status 1 (arm failed)"}
    assert first_failure([], [], U0) is None
