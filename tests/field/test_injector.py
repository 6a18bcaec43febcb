"""The fault injector on a fake clock: injections fire at their step, in order, chained by after_s."""

from __future__ import annotations

import json

import pytest

from shiner_uav.config import ConfigError
from shiner_uav.field.injector import FaultInjector
from shiner_uav.field.plan import FaultPlan, Injection
from shiner_uav.field.records import FieldState


def step(state: FieldState, sysid: int, k: int) -> None:
    state.agent_line(sysid, json.dumps({"t": 1.0, "event": "step", "k": k, "north_m": 0.0, "east_m": 0.0}))


def test_injections_fire_at_their_step_then_after_the_previous_one() -> None:
    state = FieldState(sysids=[1, 2], steps=20)
    inj = FaultInjector([Injection(action="set_mode", sysid=2, at_step=3, mode="LOITER"),
                         Injection(action="gcs_land", sysid=2, after_s=5.0)], unix_offset_s=100.0)
    assert inj.poll(0.0, state, [1, 2]) == []
    step(state, 2, 2)
    assert inj.poll(1.0, state, [1, 2]) == []
    step(state, 2, 3)
    fired = inj.poll(2.0, state, [1, 2])
    assert [(f.action, f.sysid, f.mode, f.step, f.unix_s) for f in fired] == [("set_mode", 2, "LOITER", 3, 102.0)]
    assert inj.poll(6.9, state, [1, 2]) == []
    fired = inj.poll(7.0, state, [1, 2])
    assert [(f.action, f.step) for f in fired] == [("gcs_land", None)] and inj.finished
    assert inj.first("set_mode", 2).now_s == 2.0 and inj.first("agent_kill") is None


def test_sysid_zero_waits_for_the_slowest_live_agent() -> None:
    state = FieldState(sysids=[1, 2, 3], steps=20)
    inj = FaultInjector([Injection(action="router_kill", at_step=5, after_s=1.0)])
    for k in range(6):
        step(state, 1, k)
    step(state, 2, 4)
    assert inj.poll(0.0, state, [1, 2, 3]) == []
    step(state, 2, 5)
    assert inj.poll(1.0, state, [1, 2]) == []  # armed at 1.0, fires 1 s later (agent 3 is gone)
    assert [f.action for f in inj.poll(2.0, state, [1, 2])] == ["router_kill"]


def test_a_plan_starting_without_a_step_is_refused() -> None:
    with pytest.raises(ValueError, match="at_step"):
        FaultPlan(inject=[Injection(action="router_kill", after_s=3.0)])
    with pytest.raises(ValueError, match="sysid"):
        Injection(action="agent_kill", at_step=3)
    with pytest.raises(ValueError, match="mode"):
        Injection(action="set_mode", sysid=1, at_step=3)


def test_router_injections_need_router_mode(tmp_path) -> None:
    from shiner_uav.field.scenario import load_scenario

    path = tmp_path / "s.toml"
    path.write_text('extends = "faults/zenoh-router"\nzenoh = "peer"\n')
    with pytest.raises(ConfigError, match="router"):
        load_scenario(path)
