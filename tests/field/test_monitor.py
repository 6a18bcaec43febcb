"""The flight monitor on a fake clock: what it decides from made-up agent lines, mock events and exits."""

from __future__ import annotations

import json

import pytest

from shiner_uav.field import monitor as m
from shiner_uav.field.records import FieldState
from shiner_uav.field.scenario import FieldTimeouts

T0 = 1000.0
UNIX0 = 1_700_000_000.0


def make(n: int = 3, steps: int = 5, router: bool = False, exits: dict[int, set[int]] | None = None,
         **timeouts: float) -> m.FlightMonitor:
    t = FieldTimeouts(**{"ready_s": 10.0, "takeoff_s": 30.0, "landing_s": 20.0, "gcs_land_after_s": 5.0,
                         "start_concurrency": 6, **timeouts})
    mon = m.FlightMonitor(FieldState(sysids=list(range(1, n + 1)), steps=steps), t, dt_s=1.0, mock_processes=1,
                          router=router, expected_exits=exits or {})
    assert mon.start(T0, UNIX0) == [m.SpawnMocks()]
    return mon


def line(mon: m.FlightMonitor, sysid: int, now: float, **ev: object) -> None:
    mon.agent_line(sysid, json.dumps({"t": UNIX0 + now - T0, "sysid": sysid, **ev}), now)


def mock(mon: m.FlightMonitor, sysid: int, event: str, **extra: object) -> None:
    mon.mock_line(json.dumps({"time_s": 1.0, "unix_s": UNIX0, "sysid": sysid, "event": event, **extra}))


def kinds(decisions: list[m.Decision], kind: type) -> list[m.Decision]:
    return [d for d in decisions if isinstance(d, kind)]


def fly_to_swarming(mon: m.FlightMonitor, now: float = T0 + 1) -> float:
    mon.mock_ready(0, now)
    for i in mon.state.sysids:
        mock(mon, i, "arm")
        line(mon, i, now, event="phase", phase="swarming")
        line(mon, i, now, event="step", k=0, north_m=1.0, east_m=0.0, neighbours=2)
    assert mon.phase == "taking off"
    d = mon.tick(now + 0.25)
    assert m.Mark("swarm_start") in d and mon.phase == "swarming"
    return now + 0.25


def test_agents_start_a_few_at_a_time() -> None:
    mon = make(n=4, start_concurrency=2)
    d = mon.mock_ready(0, T0 + 1)
    assert m.Mark("mocks_ready") in d
    assert kinds(d, m.SpawnAgent) == [m.SpawnAgent(1), m.SpawnAgent(2)]
    assert mon.tick(T0 + 2) == []  # both still starting
    line(mon, 1, T0 + 3, event="phase", phase="takeoff")
    d = mon.tick(T0 + 3)
    assert kinds(d, m.SpawnAgent) == [m.SpawnAgent(3)]
    line(mon, 2, T0 + 4, event="phase", phase="takeoff")
    d = mon.tick(T0 + 4)
    assert kinds(d, m.SpawnAgent) == [m.SpawnAgent(4)] and m.Mark("agents_started") in d
    assert mon.phase == "taking off"


def test_router_mode_starts_the_router_before_the_agents() -> None:
    mon = make(router=True)
    d = mon.mock_ready(0, T0 + 1)
    assert kinds(d, m.SpawnRouter) and not kinds(d, m.SpawnAgent)
    assert mon.tick(T0 + 2) == []
    d = mon.router_ready(T0 + 3)
    assert len(kinds(d, m.SpawnAgent)) == 3


def test_a_mock_that_never_gets_ready_aborts_the_run() -> None:
    mon = make()
    assert mon.tick(T0 + 5) == []
    d = mon.tick(T0 + 11)
    assert kinds(d, m.StopWorld) and "not ready after 10 s" in mon.abort_reason
    assert mon.failures[0].what == "mock start"


def test_swarm_end_once_every_agent_is_ending_then_the_world_stops_when_all_are_down() -> None:
    mon = make(n=2)
    now = fly_to_swarming(mon)
    line(mon, 1, now + 1, event="phase", phase="landing")
    assert not kinds(mon.tick(now + 1), m.Mark)
    line(mon, 2, now + 2, event="phase", phase="ending")
    assert m.Mark("swarm_end") in mon.tick(now + 2) and mon.phase == "landing"
    for i in (1, 2):
        line(mon, i, now + 3, event="step", k=4, north_m=0.0, east_m=0.0)
        mock(mon, i, "disarm")
        line(mon, i, now + 3, event="exit", code=0, reason="landed")
        d = mon.agent_exited(i, 0, now + 3)
    assert m.Mark("agents_done") in d and kinds(d, m.StopWorld)
    assert mon.failures == [] and mon.gcs_sent == {}


def test_an_agent_dying_mid_flight_fails_the_run_but_not_the_flight() -> None:
    mon = make(n=3)
    now = fly_to_swarming(mon)
    line(mon, 2, now, event="exit", code=1, reason="link gone")
    d = mon.agent_exited(2, 1, now)
    assert mon.failures and mon.failures[0].sysid == 2 and "status 1 (link gone)" in mon.failures[0].detail
    assert not kinds(d, m.StopAgents) and not mon.abort_reason  # the others carry on
    assert not kinds(d, m.GcsLand)  # it brakes on its own first
    assert not kinds(mon.tick(now + 4), m.GcsLand)
    d = mon.tick(now + 5.1)
    assert kinds(d, m.GcsLand) == [m.GcsLand(2, "its agent is gone")]
    assert not kinds(mon.tick(now + 6), m.GcsLand)  # once
    assert mon.phase == "swarming"


def test_the_ground_station_never_races_a_landing_vehicle_or_a_live_agent() -> None:
    mon = make(n=2)
    now = fly_to_swarming(mon)
    assert not kinds(mon.tick(now + 60), m.GcsLand)  # armed, but its agent flies it
    mock(mon, 1, "mode_change", mode="LAND")
    mon.agent_exited(1, 0, now + 1)  # exits (say, its landing timed out) while LAND brings it down
    assert not kinds(mon.tick(now + 30), m.GcsLand)
    mock(mon, 1, "disarm")
    assert 1 not in mon.gcs_sent


def test_a_killed_agent_is_expected_and_its_vehicle_landed_after_it_braked() -> None:
    mon = make(n=2)
    now = fly_to_swarming(mon)
    mon.agent_killed(2)
    d = mon.agent_exited(2, -9, now)
    assert mon.failures == [] and any("killed on purpose" in n.text for n in kinds(d, m.Note))
    assert kinds(mon.tick(now + 5.5), m.GcsLand) == [m.GcsLand(2, "its agent was killed")]
    assert mon.gcs_done(2, True) and mon.gcs_result == {2: True}


def test_an_exit_status_the_scenario_expects_is_not_a_failure() -> None:
    mon = make(n=2, exits={2: {4}})
    now = fly_to_swarming(mon)
    mon.agent_exited(2, 4, now)
    assert mon.failures == []
    mon.agent_exited(1, 3, now)
    assert [f.sysid for f in mon.failures] == [1]


def test_a_stalled_swarm_is_aborted_and_its_agents_told_to_land() -> None:
    mon = make(n=2, stall_s=8.0)
    now = fly_to_swarming(mon)
    line(mon, 1, now + 5, event="step", k=1, north_m=0.0, east_m=0.0)
    mon.tick(now + 5)
    assert not kinds(mon.tick(now + 10), m.StopAgents)  # agent 1 stepped 5 s ago
    d = mon.tick(now + 13.5)
    stop = kinds(d, m.StopAgents)
    assert stop and set(stop[0].sysids) == {1, 2} and "stalled" in mon.abort_reason
    assert mon.phase == "landing (stopping agents)"


def test_take_off_timeout_stops_only_the_slow_vehicles() -> None:
    mon = make(n=3)
    mon.mock_ready(0, T0 + 1)
    for i in (1, 2):
        line(mon, i, T0 + 5, event="phase", phase="ready")
    line(mon, 3, T0 + 5, event="phase", phase="arming")
    d = mon.tick(T0 + 32)
    assert kinds(d, m.StopAgents) == [m.StopAgents((3,), "take-off timeout", 20.0)]
    assert mon.failures[0].what == "take-off timeout" and not mon.abort_reason


def test_first_signal_lands_everyone_second_kills_everything() -> None:
    mon = make(n=2)
    now = fly_to_swarming(mon)
    d = mon.interrupt(now, "SIGINT")
    assert kinds(d, m.StopAgents)[0].sysids == (1, 2) and mon.interrupted
    assert mon.abort_reason == "interrupted (SIGINT)"
    d = mon.interrupt(now + 1, "SIGINT")
    assert kinds(d, m.KillAll) and kinds(d, m.StopWorld)


def test_landing_timeout_stops_the_agents_left() -> None:
    mon = make(n=2)
    now = fly_to_swarming(mon)
    for i in (1, 2):
        line(mon, i, now, event="phase", phase="landing")
    mon.tick(now)
    d = mon.tick(now + 21)
    assert kinds(d, m.StopAgents) and mon.failures[0].what == "landing timeout"


def test_a_dead_mock_ends_the_flight_without_the_ground_station() -> None:
    mon = make(n=2)
    now = fly_to_swarming(mon)
    d = mon.child_exited("mock-0", -9, now)
    assert "mock-0 exited with status -9" in mon.abort_reason and kinds(d, m.StopAgents)
    for i in (1, 2):
        d = mon.agent_exited(i, 0, now + 1)
    assert kinds(d, m.StopWorld) and not kinds(d, m.GcsLand)  # the world is gone: nobody to land


def test_expected_stop_of_a_child_is_not_a_failure() -> None:
    mon = make(router=True)
    assert mon.child_exited("zenoh-router", -9, T0, expected=True) == []
    d = mon.child_exited("zenoh-router", 1, T0)
    assert mon.failures[0].what == "router exit" and not mon.abort_reason and not kinds(d, m.StopAgents)


@pytest.mark.parametrize("mode", ["LAND", "RTL", "SMART_RTL"])
def test_landing_modes_are_left_alone_at_the_end(mode: str) -> None:
    mon = make(n=1)
    now = fly_to_swarming(mon)
    mock(mon, 1, "mode_change", mode=mode)
    mon.agent_exited(1, 0, now)
    assert mon.phase == "landing (GCS)"
    assert not kinds(mon.tick(now + 10), m.GcsLand)
    d = mon.tick(now + 21)
    assert kinds(d, m.StopWorld) and "still armed" in mon.failures[-1].detail
