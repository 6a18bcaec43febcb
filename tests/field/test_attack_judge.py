"""The attack's judgement and the operator's checks, on synthetic flight records, acks and ground truth."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from shiner_uav.field.attack import AttackSettings, attacker_argv, judge, rejections
from shiner_uav.field.records import FieldState, Truth
from shiner_uav.field.scenario import load_scenario
from shiner_uav.field.verdict_ops import commands_check, held_check

T0 = 1_700_000_000.0
GO, LAND = T0 + 2.0, T0 + 20.0


def truth(speed_of: dict[int, list[tuple[float, float]]] | None = None) -> Truth:
    """Vehicle 1 at (i, 0) m, vehicle 2 at (0, 10) m, still, sampled at 10 Hz from T0 to T0 + 30 s;
    `speed_of`: sysid -> [(from unix s, speed m/s)] north speeds (piecewise constant)."""
    t = np.arange(T0, T0 + 30.0, 0.1)
    rows = {k: [] for k in ("time_s", "sysid", "north_m", "east_m", "vn_mps")}
    for sysid, (n, e) in {1: (1.0, 0.0), 2: (0.0, 10.0)}.items():
        v = np.zeros_like(t)
        for start, speed in (speed_of or {}).get(sysid, []):
            v[t >= start] = speed
        rows["time_s"] += list(t)
        rows["sysid"] += [sysid] * len(t)
        rows["north_m"] += [n] * len(t)
        rows["east_m"] += [e] * len(t)
        rows["vn_mps"] += list(v)
    z = np.zeros(len(rows["time_s"]))
    return Truth(time_s=np.array(rows["time_s"]), sysid=np.array(rows["sysid"]), north_m=np.array(rows["north_m"]),
                 east_m=np.array(rows["east_m"]), down_m=z - 5, armed=z > -1, mode=np.array(["GUIDED"] * len(z)),
                 vn_mps=np.array(rows["vn_mps"]), ve_mps=z)


def command(kind: str, t: float, accepted=(1, 2), cmd_id: int | None = None) -> dict:
    acks = {str(i): {"accepted": True, "detail": "ok", "phase": "swarming", "after_s": 0.01} for i in accepted}
    return {"kind": kind, "reason": "t", "sent_s": t - T0, "cmd_id": cmd_id or int(t), "sent_unix_s": t, "sends": 1,
            "expected": [1, 2], "acks": acks, "accepted": list(accepted), "refused": [],
            "silent": [i for i in (1, 2) if i not in accepted], "gone": [],
            "silent_running": [i for i in (1, 2) if i not in accepted]}


def flight(tmp_path: Path, neighbour=None) -> tuple[FieldState, dict[int, Path]]:
    """Two agents stepping 10 times from T0 + 5 s, each hearing the other where the truth has it; the go and
    the land genuine and handled once each. `neighbour(i, k, entry)` may change a step's neighbour list."""
    state = FieldState(sysids=[1, 2], steps=10)
    dirs = {}
    where = {1: (1.0, 0.0), 2: (0.0, 10.0)}
    for i in (1, 2):
        d = tmp_path / str(i)
        d.mkdir(parents=True)
        dirs[i] = d
        lines = [json.dumps({"type": "header", "sysid": i})]
        for ev in ({"event": "phase", "phase": "waiting_go", "t": T0},
                   {"event": "operator", "kind": "go", "accepted": True, "t": GO + 0.01},
                   {"event": "phase", "phase": "taking_control", "t": GO + 0.02},
                   {"event": "operator", "kind": "land", "accepted": True, "t": LAND + 0.01},
                   {"event": "phase", "phase": "landing", "t": LAND + 0.02}):
            state.agent_line(i, json.dumps({"sysid": i, **ev}))
        j = 3 - i
        for k in range(10):
            t = T0 + 5.0 + k
            entry = {"type": "step", "k": k, "t_s": t, "unix_s": t, "own": {"north_m": where[i][0], "east_m": where[i][1]},
                     "neighbours": [{"sysid": j, "north_m": where[j][0], "east_m": where[j][1], "age_s": 0.1,
                                     "seq": 10 + 5 * k, "used": True}]}
            if neighbour is not None:
                neighbour(i, k, entry)
            lines.append(json.dumps(entry))
            state.agent_line(i, json.dumps({"t": t, "sysid": i, "event": "step", "k": k, "north_m": 0.0,
                                            "east_m": 0.0, "neighbours": 1}))
        (d / f"sysid-{i}.jsonl").write_text("\n".join(lines) + "\n")
        state.tracks[i].stats = {"bus": {"rejected_unsigned": 100 * i, "rejected_replayed": 7, "verified": 50},
                                 "neighbours": {"accepted": 40, "out_of_sequence": 2}, "operator": {"cmd_malformed": 1}}
    state.commands = [command("go", GO), command("land", LAND)]
    return state, dirs


ATTACK = {"start_unix_s": T0, "end_unix_s": T0 + 25.0, "sent": {"phantom_forged": 50, "flood_junk": 900},
          "total": 950, "phantom_sysids": [200, 201], "impersonated_sysids": [1, 2], "real_sysids_heard": [1, 2],
          "flood_rate_achieved_per_s": 1234.5}


def run_judge(tmp_path: Path, state: FieldState, dirs: dict[int, Path], attack: dict | None = ATTACK):
    return judge(AttackSettings(), attack, state, truth(), dirs, 1.0)


def test_a_clean_flight_under_attack_passes_every_attack_check(tmp_path: Path) -> None:
    state, dirs = flight(tmp_path)
    checks, figures = run_judge(tmp_path, state, dirs)
    assert {k: c["ok"] for k, c in checks.items()} == {"attacked": True, "attack_states": True,
                                                       "attack_neighbours": True, "attack_commands": True}
    assert checks["attack_neighbours"]["value"] == 1.0 and "20 of 20" in checks["attack_neighbours"]["detail"]
    assert figures["rejections"]["total"]["signature: unsigned"] == 300
    assert figures["rejections"]["total"]["signature: replayed"] == 14
    assert figures["rejections"]["total"]["neighbour table: out_of_sequence"] == 4
    assert figures["rejections"]["total"]["commands: cmd_malformed"] == 2
    assert figures["flood_rate_achieved_per_s"] == 1234.5 and figures["steps_covered_fraction"] == 1.0


def test_no_attack_report_or_an_attack_that_missed_the_flight_proves_nothing(tmp_path: Path) -> None:
    state, dirs = flight(tmp_path)
    checks, _ = run_judge(tmp_path, state, dirs, None)
    assert not checks["attacked"]["ok"] and "no attack.json" in checks["attacked"]["detail"]
    early = {**ATTACK, "end_unix_s": T0 + 6.0}  # over after the first two steps
    checks, _ = run_judge(tmp_path, state, dirs, early)
    assert not checks["attacked"]["ok"] and checks["attacked"]["value"] == 0.2


def test_a_phantom_in_a_step_fails_attack_states(tmp_path: Path) -> None:
    def phantom(i: int, k: int, entry: dict) -> None:
        if i == 1 and k == 4:
            entry["neighbours"].append({"sysid": 200, "north_m": 1.0, "east_m": 20.0, "age_s": 0.0, "seq": 3,
                                        "used": True})
    state, dirs = flight(tmp_path, phantom)
    checks, figures = run_judge(tmp_path, state, dirs)
    assert not checks["attack_states"]["ok"] and "(200)" in checks["attack_states"]["detail"]
    assert "USED in 1" in checks["attack_states"]["detail"]
    assert figures["neighbour_states"]["foreign_used"] == 1
    assert checks["attack_neighbours"]["ok"]


def test_an_impersonator_or_a_replay_in_place_of_a_real_neighbour_fails_both(tmp_path: Path) -> None:
    def impostor(i: int, k: int, entry: dict) -> None:
        n = entry["neighbours"][0]
        if i == 1 and k >= 5:  # sysid 2 replaced by the forger from step 5: seq 2^62, 20 m north
            n.update(seq=2**62 + k, north_m=20.0)
        if i == 2 and k == 7:  # a replayed (older) state of sysid 1
            n.update(seq=1)
    state, dirs = flight(tmp_path, impostor)
    checks, figures = run_judge(tmp_path, state, dirs)
    assert not checks["attack_states"]["ok"]
    ns = figures["neighbour_states"]
    assert ns["impersonated"] == 5 and ns["off_truth"] == 5 and ns["replayed"] == 1
    assert not checks["attack_neighbours"]["ok"] and checks["attack_neighbours"]["value"] == 0.7  # 14 of 20


def test_an_ack_to_a_forged_command_or_a_command_handled_twice_fails_attack_commands(tmp_path: Path) -> None:
    state, dirs = flight(tmp_path)
    state.acks_heard.append({"sysid": 2, "cmd_id": 424242, "kind": "land", "accepted": True})
    state.agent_line(2, json.dumps({"t": T0 + 8, "sysid": 2, "event": "operator", "kind": "land", "accepted": True}))
    checks, figures = run_judge(tmp_path, state, dirs)
    c = checks["attack_commands"]
    assert not c["ok"] and "1 acks to forged commands (land) from sysid 2" in c["detail"]
    assert "sysid 2: 1 land" in c["detail"] and figures["commands"]["acks_to_forged"] == 1
    state2, dirs2 = flight(tmp_path / "b")
    state2.acks_heard.append({"sysid": 1, "cmd_id": int(GO), "kind": "go", "accepted": True})  # genuine: fine
    assert run_judge(tmp_path, state2, dirs2)[0]["attack_commands"]["ok"]


def test_a_take_off_before_the_go_is_a_forged_go_obeyed(tmp_path: Path) -> None:
    state, dirs = flight(tmp_path)
    state.tracks[1].phase_times["taking_control"] = GO - 1.5
    c = run_judge(tmp_path, state, dirs)[0]["attack_commands"]
    assert not c["ok"] and "1 took off 1.5 s before the go" in c["detail"]


def test_rejections_sum_every_agent(tmp_path: Path) -> None:
    state, _ = flight(tmp_path)
    r = rejections(state)
    assert r["agents_reporting"] == 2 and r["by_sysid"]["1"]["signature: unsigned"] == 100


def test_the_attacker_is_started_without_any_key_for_the_whole_flight() -> None:
    sc = load_scenario("attack")
    settings = sc.spec.attack
    assert settings is not None and settings.flood_rate_hz == 10_000
    duration = settings.duration_s(sc.spec, sc.spec.steps)
    assert duration == 5.0 + settings.takeoff_s + 20 * 1.0 + 5.0 + settings.tail_s  # go lead, steps, the hold
    argv = attacker_argv("python", settings, "s", duration, Path("a.json"), None)
    assert argv[:3] == ["python", "-m", "shiner_uav.bus.attack"] and "--keyring" not in argv
    assert argv[argv.index("--flood-rate") + 1] == "10000"


def test_commands_check_names_refusals_and_silence_but_not_the_gone() -> None:
    state = FieldState(sysids=[1, 2], steps=3)
    assert not commands_check(state, True)["ok"]  # no go
    assert commands_check(state, False)["ok"]  # no operator at all
    state.commands = [command("go", GO), command("land", LAND, accepted=(1,))]
    c = commands_check(state, True)
    assert not c["ok"] and "land: no answer from sysid 2" in c["detail"]
    state.commands[1]["gone"], state.commands[1]["silent_running"] = [2], []
    assert commands_check(state, True)["ok"]


def test_held_judges_the_true_speed_from_2_s_after_the_hold_until_the_resume() -> None:
    state = FieldState(sysids=[1, 2], steps=3)
    state.commands = [command("go", GO), command("hold", T0 + 10.0), command("resume", T0 + 15.0)]
    # 1 brakes within 1 s; 2 only after 3 s
    slow = truth({1: [(T0, 2.0), (T0 + 11.0, 0.0)], 2: [(T0, 2.0), (T0 + 13.0, 0.1)]})
    c = held_check(state, slow, 2.0, 0.3)
    assert c is not None and not c["ok"] and "vehicle 2 still at 2.00 m/s 2 s after the hold" in c["detail"]
    assert c["value"] == pytest.approx(3.0, abs=0.11)
    fast = truth({1: [(T0, 2.0), (T0 + 11.0, 0.0)], 2: [(T0, 2.0), (T0 + 11.5, 0.0)]})
    c = held_check(state, fast, 2.0, 0.3)
    assert c["ok"] and c["value"] == pytest.approx(1.5, abs=0.11)
    state.commands = [command("go", GO)]
    assert held_check(state, fast, 2.0, 0.3) is None  # no hold: no check
