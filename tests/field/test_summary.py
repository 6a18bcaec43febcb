"""The summary from synthetic records: convergence from ground truth, landed, expected faults, the verdict."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from shiner_uav.field.analysis import envelope_check, field_convergence, radius_key, sim_envelope, truth_offset_s
from shiner_uav.field.expect import Evidence, expected_event, expected_failsafe
from shiner_uav.field.orchestrator import FieldOptions, RunResult
from shiner_uav.field.records import FieldState, load_truth
from shiner_uav.field.run import flight_model
from shiner_uav.field.scenario import load_scenario
from shiner_uav.field.summary import build_summary
from shiner_uav.field.verdict import landed_sysids

T0_UNIX = 1_700_000_000.0
MOCK_T0 = 100.0  # the mock's clock reads 100 s at unix T0_UNIX


def synthetic(tmp_path: Path, steps: int = 4, dt_s: float = 1.0, landed: bool = True,
              failsafe_sysid: int | None = None, timeout_sysid: int | None = None,
              late_step: int | None = None) -> tuple[FieldState, Path]:
    """Two vehicles flying straight at the origin: agent logs, mock events and a truth CSV."""
    state = FieldState(sysids=[1, 2], steps=steps)
    rows = ["time_s,sysid,north_m,east_m,down_m,vn_mps,ve_mps,vd_mps,mode,armed,brightness"]
    starts = {1: (20.0, 0.0), 2: (0.0, -40.0)}
    for i, (n0, e0) in starts.items():
        state.agent_line(i, json.dumps({"t": T0_UNIX, "sysid": i, "event": "phase", "phase": "takeoff"}))
        state.mock_line(json.dumps({"time_s": MOCK_T0, "sysid": i, "event": "arm"}))
        state.mock_line(json.dumps({"time_s": MOCK_T0, "sysid": i, "event": "takeoff"}))
        swarm_t0 = T0_UNIX + 10.0
        for k in range(steps):
            f = 1.0 - k / steps
            state.agent_line(i, json.dumps({"t": swarm_t0 + k * dt_s, "sysid": i, "event": "step", "k": k,
                                            "steps": steps, "north_m": n0 * f + 0.3, "east_m": e0 * f,
                                            "brightness": 1.0, "neighbours": 2, "neighbour_age_s": [0.1 * (k + 1)],
                                            "compute_s": 0.001, "deadline_miss": k == late_step}))
        for j in range(0, int((10 + steps * dt_s + 5) * 10) + 1):
            tu = T0_UNIX + j / 10
            f = float(np.clip((tu - swarm_t0) / (steps * dt_s), 0.0, 1.0))
            end = j == int((10 + steps * dt_s + 5) * 10)
            armed = not (landed and end)
            rows.append(f"{tu - T0_UNIX + MOCK_T0:.2f},{i},{n0 * (1 - f):.4f},{e0 * (1 - f):.4f},"
                        f"{0.0 if not armed else -10.0},0,0,0,GUIDED,{int(armed)},0")
        if landed:
            state.mock_line(json.dumps({"time_s": MOCK_T0 + 30, "sysid": i, "event": "disarm"}))
        state.agent_line(i, json.dumps({"t": swarm_t0 + steps * dt_s, "sysid": i, "event": "phase", "phase": "done"}))
        state.agent_line(i, json.dumps({"t": swarm_t0 + steps * dt_s, "sysid": i, "event": "exit", "code": 0,
                                        "reason": "landed"}))
        state.tracks[i].process_code = 0
    if failsafe_sysid:
        state.agent_line(failsafe_sysid, json.dumps({"t": T0_UNIX + 11, "sysid": failsafe_sysid, "event": "failsafe",
                                                     "kind": "position_stale", "action": "hold"}))
    if timeout_sysid:
        state.mock_line(json.dumps({"time_s": MOCK_T0 + 12, "sysid": timeout_sysid, "event": "guided_timeout"}))
    for kind, t in (("go", 5.0), ("land", 10.0 + steps * dt_s)):  # the operator's go and land, answered by both
        state.commands.append(command_record(kind, t))
    truth = tmp_path / "truth.csv"
    truth.write_text("\n".join(rows) + "\n")
    return state, truth


def command_record(kind: str, t: float, refused: tuple[int, ...] = (), silent: tuple[int, ...] = ()) -> dict:
    """A command as the monitor keeps it (the CommandOutcome JSON of shiner_uav.ground.commands, plus when)."""
    acks = {str(i): {"accepted": i not in refused, "detail": "no" if i in refused else "ok", "phase": "swarming",
                     "after_s": 0.01} for i in (1, 2) if i not in silent}
    return {"kind": kind, "reason": "test", "sent_s": t, "cmd_id": int(t * 1000) + 7, "sent_unix_s": T0_UNIX + t,
            "sends": 1, "expected": [1, 2], "acks": acks, "accepted": [i for i in (1, 2) if str(i) in acks
                                                                       and i not in refused],
            "refused": list(refused), "silent": list(silent), "gone": [], "silent_running": list(silent)}


def _options(tmp_path: Path, steps: int) -> FieldOptions:
    return FieldOptions(out=tmp_path, vehicles=2, steps=steps, seed=1, autopilot="ardupilot", backend="pymavlink",
                        base_port=18000)


def test_truth_clock_is_aligned_by_the_takeoff_events(tmp_path: Path) -> None:
    state, path = synthetic(tmp_path)
    assert truth_offset_s(state, load_truth([path])) == pytest.approx(T0_UNIX - MOCK_T0)


def test_convergence_comes_from_ground_truth_at_step_times(tmp_path: Path) -> None:
    state, path = synthetic(tmp_path, steps=4)
    conv = field_convergence(state, load_truth([path]), np.zeros(2), 1.0, [10.0, 30.0])
    assert conv.source == "truth"
    # at step k both vehicles are (1 - k/4) of the way: distances 20 and 40 shrink linearly
    assert conv.median_distance_m.tolist() == pytest.approx([30.0, 22.5, 15.0, 7.5, 0.0], abs=0.05)
    assert conv.fraction_within[radius_key(10.0)].tolist() == pytest.approx([0, 0, 0.5, 1, 1])
    assert conv.fraction_within[radius_key(30.0)].tolist() == pytest.approx([0.5, 1, 1, 1, 1])


def test_convergence_falls_back_to_the_agents_reports_without_truth(tmp_path: Path) -> None:
    state, _ = synthetic(tmp_path, steps=4)
    conv = field_convergence(state, None, np.zeros(2), 1.0, [10.0])
    assert conv.source == "agents"
    assert conv.positions_m[0, 0].tolist() == pytest.approx([20.3, 0.0])


def test_landed_needs_disarmed_on_the_ground(tmp_path: Path) -> None:
    state, path = synthetic(tmp_path, landed=False)
    assert landed_sysids(state, load_truth([path])) == []
    state, path = synthetic(tmp_path, landed=True)
    assert landed_sysids(state, load_truth([path])) == [1, 2]


def _summary(tmp_path: Path, scenario_name: str = "faults/_base", **kw: object) -> dict:
    steps = 4
    state, path = synthetic(tmp_path, steps=steps, **kw)  # type: ignore[arg-type]
    sc = load_scenario(scenario_name)
    truth = load_truth([path])
    conv = field_convergence(state, truth, np.zeros(2), 1.0, [5.0, 10.0, 15.0])
    result = RunResult(state=state, spawn_ne_m=np.zeros((2, 2)), truth_paths=[path], events_paths=[],
                       mock_codes=[0])
    return build_summary(sc, _options(tmp_path, steps), result, truth, conv, None)


def test_summary_of_a_clean_run(tmp_path: Path) -> None:
    s = _summary(tmp_path)
    assert s["exit_code"] == 0, s["exit_reason"]
    assert all(c["ok"] for c in s["verdict"].values()) and s["first_failure"] is None
    assert s["vehicles"] == 2 and s["landed"] == 2
    assert s["guided_timeouts"] == 0 and s["failsafes"] == []
    assert s["step_deadline_misses"] == 0 and s["steps_reported"] == 8
    assert s["median_distance_start_m"] == pytest.approx(30.0, abs=0.05)
    assert s["median_distance_end_m"] == pytest.approx(0.0, abs=0.05)
    assert s["fraction_within"] == {"5": 1.0, "10": 1.0, "15": 1.0}
    assert s["neighbour_age_s"]["p50"] == pytest.approx(0.25)
    json.dumps(s)  # serialisable as it is


def test_late_steps_fail_the_deadline_check(tmp_path: Path) -> None:
    s = _summary(tmp_path, late_step=1)
    assert s["step_deadline_misses"] == 2 and s["exit_code"] == 1
    assert s["verdict"]["deadlines"] == {"ok": False, "value": 0.25, "threshold": 0.05, "detail": "2 of 8 steps late"}


def test_not_landed_fails_with_the_sysids(tmp_path: Path) -> None:
    s = _summary(tmp_path, landed=False)
    assert s["exit_code"] == 1 and not s["verdict"]["landed"]["ok"]
    assert s["exit_reason"].startswith("landed: 0/2 landed") and "sysid 1, 2" in s["exit_reason"]
    assert s["verdict"]["landed"]["value"] == 0 and s["verdict"]["landed"]["threshold"] == 2


def test_unexpected_failsafe_fails_the_run_and_is_the_first_failure(tmp_path: Path) -> None:
    s = _summary(tmp_path, failsafe_sysid=2)
    assert s["exit_code"] == 1 and "position_stale" in s["exit_reason"]
    assert s["failsafes"][0]["sysid"] == 2
    assert s["first_failure"]["sysid"] == 2 and s["first_failure"]["what"] == "failsafe"


def test_an_isolated_agent_is_not_a_failure(tmp_path: Path) -> None:
    state, path = synthetic(tmp_path)
    state.agent_line(1, json.dumps({"t": T0_UNIX + 11, "sysid": 1, "event": "failsafe", "kind": "no_neighbours",
                                    "action": "environment_only"}))
    sc = load_scenario("faults/_base")
    truth = load_truth([path])
    conv = field_convergence(state, truth, np.zeros(2), 1.0, [15.0])
    result = RunResult(state=state, spawn_ne_m=np.zeros((2, 2)), truth_paths=[path], events_paths=[], mock_codes=[0])
    s = build_summary(sc, _options(tmp_path, 4), result, truth, conv, None)
    assert s["exit_code"] == 0, s["exit_reason"]
    assert s["failsafes"][0]["kind"] == "no_neighbours" and s["unexpected"] == []


def test_unexpected_guided_timeout_fails_the_run(tmp_path: Path) -> None:
    s = _summary(tmp_path, timeout_sysid=1)
    assert s["exit_code"] == 1 and "guided_timeout" in s["exit_reason"]
    assert s["guided_timeouts"] == 1 and s["verdict"]["failsafes"]["value"] == 1


def test_faults_scenario_expects_only_its_own_victims() -> None:
    expect = load_scenario("faults").spec.expect
    ev = Evidence(state=FieldState(sysids=list(range(1, 9)), steps=40), steps=40, dt_s=1.5)
    assert expected_failsafe(expect, {"sysid": 3, "kind": "position_stale", "action": "hold"})
    assert expected_failsafe(expect, {"sysid": 1, "kind": "heartbeat_lost", "action": "x"})  # loss on every link
    assert not expected_failsafe(expect, {"sysid": 1, "kind": "position_stale", "action": "hold"})
    assert not expected_failsafe(expect, {"sysid": 1, "kind": "pilot_mode_change", "action": "wait"})
    assert expected_event(expect, ev, {"sysid": 3, "event": "guided_timeout", "unix_s": 5.0})
    assert not expected_event(expect, ev, {"sysid": 1, "event": "guided_timeout", "unix_s": 5.0})
    assert not expected_event(expect, ev, {"sysid": 5, "event": "guided_timeout", "unix_s": 5.0})  # no kill yet


def test_sim_envelope_brackets_the_simulator_itself() -> None:
    sc = load_scenario("quick")
    start = sc.spec.layout.positions(6)
    env = sim_envelope(sc.field, sc.spec.rule.params(), start, 12, list(range(1, 7)), 3, 8, [15.0],
                       flight_model(sc, 6, "ardupilot"))
    assert env.median_distance_m.shape == (9, 13) and env.seeds == [3] + list(range(4, 12))
    assert np.array_equal(env.twin_median_distance_m, env.median_distance_m[0])
    assert np.all(env.median_distance_m[:, 0] == env.median_distance_m[0, 0])
    # a "field" run that is the simulator with one of the envelope's seeds is inside by construction
    from shiner_uav.field.analysis import Convergence

    conv = Convergence(positions_m=np.zeros((13, 6, 2)), median_distance_m=env.median_distance_m[3],
                       fraction_within={"15": env.fraction_within["15"][3]}, source="truth")
    check = envelope_check(conv, env, 15.0)
    assert check["inside"] and check["median_inside"] and check["fraction_inside"]
    conv_far = Convergence(positions_m=np.zeros((13, 6, 2)), median_distance_m=env.median_distance_m[3] + 1e3,
                           fraction_within={"15": env.fraction_within["15"][3]}, source="truth")
    assert not envelope_check(conv_far, env, 15.0)["inside"]


def test_current_step_ignores_agents_that_are_gone() -> None:
    state = FieldState(sysids=[1, 2], steps=10)
    for i, k in ((1, 7), (2, 3)):
        state.agent_line(i, json.dumps({"t": 1.0, "sysid": i, "event": "step", "k": k, "steps": 10,
                                        "north_m": 0.0, "east_m": 0.0}))
    assert state.current_step() == 3
    state.tracks[2].process_code = -9  # killed: it will never step again
    assert state.current_step() == 7
