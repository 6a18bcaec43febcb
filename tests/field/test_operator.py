"""The field test's operator on a fake clock: when it sends go, the planned commands and land, and what it keeps."""

from __future__ import annotations

import json

import pytest

from shiner_uav.config import ConfigError
from shiner_uav.field import monitor as m
from shiner_uav.field.operator import GroundOperator, OperatorSettings, PlannedCommand, SendCommand
from shiner_uav.field.records import FieldState
from shiner_uav.field.scenario import FieldTimeouts, load_scenario

T0 = 1000.0
UNIX0 = 1_700_000_000.0
REF = (40.0, -88.0, 222.0)


def settings(**kw: object) -> OperatorSettings:
    return OperatorSettings(**kw)  # type: ignore[arg-type]


def say(state: FieldState, sysid: int, now: float, **ev: object) -> None:
    state.agent_line(sysid, json.dumps({"t": UNIX0 + now - T0, "sysid": sysid, **ev}))


def step(state: FieldState, sysid: int, k: int, now: float) -> None:
    say(state, sysid, now, event="step", k=k, north_m=0.0, east_m=0.0, neighbours=1)


def test_go_waits_for_every_running_agent_to_wait_for_it_then_go_after_s() -> None:
    state = FieldState(sysids=[1, 2, 3], steps=5)
    op = GroundOperator(settings(go_after_s=2.0), 5, REF)
    say(state, 1, T0, event="phase", phase="waiting_go")
    say(state, 2, T0, event="phase", phase="waiting_go")
    say(state, 3, T0, event="phase", phase="waiting_healthy")
    assert op.go(T0 + 1, state, [1, 2, 3]) is None  # 3 still booting
    assert op.waiting(state, [1, 2, 3]) == [1, 2]
    say(state, 3, T0 + 2, event="phase", phase="waiting_go")
    assert op.go(T0 + 2, state, [1, 2, 3]) is None  # all wait from now: go_after_s more
    assert op.go(T0 + 3.9, state, [1, 2, 3]) is None
    go = op.go(T0 + 4.0, state, [1, 2, 3])
    assert go == SendCommand("go", (1, 2, 3), REF, "every agent waits for the go on the ground")
    assert op.go(T0 + 5, state, [1, 2, 3]) is None  # once
    assert op.sent_at("go") == T0 + 4.0


def test_a_partial_go_goes_to_those_that_wait() -> None:
    state = FieldState(sysids=[1, 2], steps=5)
    op = GroundOperator(settings(), 5, REF)
    say(state, 2, T0, event="phase", phase="waiting_go")
    go = op.go_partial(T0, state, [1, 2], "timeout")
    assert go is not None and go.expected == (2,) and go.reference == REF


def test_planned_hold_and_resume_then_land_after_the_slowest_reports_step_t() -> None:
    state = FieldState(sysids=[1, 2], steps=6)
    plan = [PlannedCommand(kind="hold", at_step=2), PlannedCommand(kind="resume", after_s=3.0)]
    op = GroundOperator(settings(commands=plan), 6, REF)
    assert op.poll(T0, state, [1, 2]) == []  # nothing before the go
    op.sent.append(("go", T0))
    for k in range(3):
        step(state, 1, k, T0 + 1 + k)
    step(state, 2, 0, T0 + 1)
    step(state, 2, 1, T0 + 2)
    assert op.poll(T0 + 3, state, [1, 2]) == []  # the slowest (2) is at step 1
    step(state, 2, 2, T0 + 3.1)
    (hold,) = op.poll(T0 + 3.2, state, [1, 2])
    assert hold.kind == "hold" and hold.expected == (1, 2) and hold.reference is None
    assert op.poll(T0 + 6.1, state, [1, 2]) == []  # resume 3 s after the hold was sent
    (resume,) = op.poll(T0 + 6.2, state, [1, 2])
    assert resume.kind == "resume" and "+ 3 s" in resume.reason
    for k in range(3, 6):
        step(state, 1, k, T0 + 7 + k)
    assert op.poll(T0 + 13, state, [1, 2]) == []  # 2 is still at step 2
    for k in range(3, 6):
        step(state, 2, k, T0 + 7 + k)
    (land,) = op.poll(T0 + 13.1, state, [1, 2])
    assert land.kind == "land" and "step 5" in land.reason
    assert op.poll(T0 + 14, state, [1, 2]) == []  # once


def test_land_waits_for_a_late_agent_only_late_steps_beyond_t() -> None:
    state = FieldState(sysids=[1, 2], steps=4)
    op = GroundOperator(settings(late_steps=3), 4, REF)
    op.sent.append(("go", T0))
    step(state, 2, 0, T0)
    for k in range(6):
        step(state, 1, k, T0 + k)
    assert op.poll(T0 + 6, state, [1, 2]) == []  # leader at step 5: 2 beyond T - 1 = 3
    step(state, 1, 6, T0 + 6.5)
    (land,) = op.poll(T0 + 7, state, [1, 2])
    assert land.kind == "land" and "not finished: sysid 2" in land.reason


def test_agents_that_ended_on_their_own_need_no_land() -> None:
    state = FieldState(sysids=[1], steps=4)
    op = GroundOperator(settings(), 4, REF)
    op.sent.append(("go", T0))
    step(state, 1, 1, T0)
    say(state, 1, T0 + 1, event="phase", phase="landing")  # a failsafe landed it
    assert op.poll(T0 + 2, state, [1]) == []


def test_a_silent_vehicle_that_had_ended_is_gone_not_silent() -> None:
    op = GroundOperator(settings(timeout_s=5.0), 4, REF)
    d = SendCommand("land", (1, 2, 3), None, "t")
    outcome = {"cmd_id": 9, "sent_unix_s": UNIX0, "sends": 10, "expected": [1, 2, 3], "acks": {},
               "accepted": [1], "refused": [], "silent": [2, 3]}
    rec = op.done(d, 20.0, outcome, {2: 22.0, 3: 40.0})
    assert rec["gone"] == [2] and rec["silent_running"] == [3] and rec["sent_s"] == 20.0


@pytest.mark.parametrize("table, message", [
    ({"mode": "none", "commands": [{"kind": "hold", "at_step": 1}]}, "need mode"),
    ({"commands": [{"kind": "resume", "after_s": 1.0}]}, "needs `at_step`"),
    ({"commands": [{"kind": "land", "at_step": 1}]}, "land"),
    ({"timeout_s": 0}, "timeout_s"),
])
def test_bad_operator_tables_are_refused_naming_the_key(tmp_path, table, message) -> None:
    import tomli_w

    from shiner_uav.config import config_dir

    text = (config_dir() / "field" / "quick.toml").read_text() + "\n" + tomli_w.dumps({"operator": table})
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message):
        load_scenario(path)


# -- the monitor with an operator ---------------------------------------------------------------------------


def make(n: int = 2, steps: int = 3, signing: bool = False, attack: bool = False, **op: object) -> m.FlightMonitor:
    t = FieldTimeouts(ready_s=10.0, takeoff_s=30.0, landing_s=20.0, gcs_land_after_s=5.0)
    state = FieldState(sysids=list(range(1, n + 1)), steps=steps)
    mon = m.FlightMonitor(state, t, dt_s=1.0, mock_processes=1, signing=signing, attack=attack,
                          operator=GroundOperator(settings(**op), steps, REF))
    assert mon.start(T0, UNIX0) == [m.SpawnMocks()]
    return mon


def line(mon: m.FlightMonitor, sysid: int, now: float, **ev: object) -> None:
    mon.agent_line(sysid, json.dumps({"t": UNIX0 + now - T0, "sysid": sysid, **ev}), now)


def kinds(decisions: list, kind: type) -> list:
    return [d for d in decisions if isinstance(d, kind)]


def test_the_monitor_waits_for_the_go_sends_it_and_keeps_every_answer() -> None:
    mon = make()
    d = mon.mock_ready(0, T0 + 1)
    assert len(kinds(d, m.SpawnAgent)) == 2 and mon.phase == "waiting for go"
    assert kinds(mon.tick(T0 + 2), SendCommand) == []
    for i in (1, 2):
        line(mon, i, T0 + 3, event="phase", phase="waiting_go")
    (go,) = kinds(mon.tick(T0 + 3), SendCommand)
    assert go.kind == "go" and go.reference == REF and mon.phase == "taking off"
    outcome = {"cmd_id": 5, "sent_unix_s": UNIX0 + 3, "sends": 1, "expected": [1, 2],
               "acks": {"1": {"accepted": True, "detail": "go: taking off", "phase": "waiting_go", "after_s": 0.01},
                        "2": {"accepted": False, "detail": "refused: far", "phase": "waiting_go", "after_s": 0.02}},
               "accepted": [1], "refused": [2], "silent": []}
    notes = kinds(mon.command_done(go, T0 + 3, outcome, T0 + 3.1), m.Note)
    assert "go at t = 3.0 s" in notes[0].text and "REFUSED by 2 (refused: far)" in notes[0].text
    assert mon.state.commands[0]["kind"] == "go" and mon.state.commands[0]["refused"] == [2]
    # airborne and stepping: the land after the third step
    for i in (1, 2):
        mon.mock_line(json.dumps({"time_s": 1.0, "sysid": i, "event": "arm"}))
        for k in range(3):
            line(mon, i, T0 + 10 + k, event="step", k=k, north_m=0.0, east_m=0.0, neighbours=1)
    lands = [c for c in kinds(mon.tick(T0 + 13), SendCommand) if c.kind == "land"]
    assert len(lands) == 1 and lands[0].expected == (1, 2)


def test_signing_is_provisioned_before_any_agent_and_its_failure_aborts() -> None:
    mon = make(signing=True)
    d = mon.mock_ready(0, T0 + 1)
    assert kinds(d, m.ProvisionSigning) and not kinds(d, m.SpawnAgent) and mon.phase == "provisioning signing"
    assert not kinds(mon.tick(T0 + 2), m.SpawnAgent)
    d = mon.signing_done(True, "2 vehicles provisioned", T0 + 3)
    assert len(kinds(d, m.SpawnAgent)) == 2 and m.Mark("signing_provisioned") in d
    bad = make(signing=True)
    bad.mock_ready(0, T0 + 1)
    d = bad.signing_done(False, "sysid 2: no HEARTBEAT", T0 + 2)
    assert kinds(d, m.StopWorld) and not kinds(d, m.SpawnAgent)
    assert bad.failures[0].what == "signing" and "no HEARTBEAT" in bad.abort_reason


def test_the_attacker_starts_when_every_agent_waits_before_the_go() -> None:
    mon = make(attack=True, go_after_s=5.0)
    mon.mock_ready(0, T0 + 1)
    for i in (1, 2):
        line(mon, i, T0 + 2, event="phase", phase="waiting_go")
    d = mon.tick(T0 + 2)
    assert kinds(d, m.SpawnAttacker) and not kinds(d, SendCommand)
    assert not kinds(mon.tick(T0 + 3), m.SpawnAttacker)  # once
    assert not kinds(mon.tick(T0 + 6.9), SendCommand)
    assert [c.kind for c in kinds(mon.tick(T0 + 7), SendCommand)] == ["go"]


def test_an_agent_that_never_waits_for_the_go_is_given_up_and_the_others_go() -> None:
    mon = make()
    mon.mock_ready(0, T0 + 1)
    line(mon, 1, T0 + 2, event="phase", phase="waiting_go")
    line(mon, 2, T0 + 2, event="phase", phase="waiting_healthy")
    assert not kinds(mon.tick(T0 + 30), SendCommand)
    d = mon.tick(T0 + 31.5)
    assert kinds(d, m.StopAgents)[0].sysids == (2,)
    (go,) = kinds(d, SendCommand)
    assert go.expected == (1,) and mon.failures[0].what == "take-off timeout"
