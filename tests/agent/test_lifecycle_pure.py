"""The lifecycle state machine alone: made-up vehicle states on made-up times, no I/O at all."""

from __future__ import annotations

import dataclasses

import pytest

from shiner_uav.agent.lifecycle import (
    EXIT_ERROR,
    EXIT_FAILSAFE,
    Command,
    Exit,
    Lifecycle,
    Log,
    Phase,
    Step,
    Tick,
)
from shiner_uav.bus.wire import FlightState
from shiner_uav.link.base import VehicleState

from .conftest import base_config

UNIX0 = 1_700_000_000.25


def _healthy(now: float, **kw) -> VehicleState:
    base = dict(heartbeat_time_s=now, autopilot="ardupilot", mode="STABILIZE", armed=False, in_air=False,
                gps_fix_type=3, position_time_s=now, lat_deg=47.397742, lon_deg=8.545594, alt_amsl_m=488.0,
                relative_alt_m=0.0, battery_remaining_pct=90.0, sensor_value=1.0, sensor_time_s=now)
    base.update(kw)
    return VehicleState(**base)


def _tick(lc: Lifecycle, now: float, **kw):
    return lc.tick(Tick(now, UNIX0 + now, _healthy(now, **kw)))


def _commands(actions):
    return [a for a in actions if isinstance(a, Command)]


def _fly_to_ready(lc: Lifecycle) -> float:
    now = 0.0
    (connect,) = _commands(lc.start(now))
    lc.command_done(connect.id, None, now)
    (take,) = _commands(_tick(lc, 0.1))
    assert take.name == "take_control"
    (arm,) = _commands(lc.command_done(take.id, None, 0.2))
    (takeoff,) = _commands(lc.command_done(arm.id, None, 0.3))
    assert takeoff.name == "takeoff" and takeoff.arg == lc.target_alt_m
    lc.command_done(takeoff.id, None, 0.4)
    _tick(lc, 1.0, mode="GUIDED", armed=True, in_air=True, relative_alt_m=lc.target_alt_m)
    assert lc.phase is Phase.READY
    return 1.0


def test_connect_retries_then_gives_up_after_the_timeout():
    lc = Lifecycle(base_config(timeouts={"connect_s": 5.0, "retry_s": 1.0}), 1, steps=3, go_now=True)
    (cmd,) = _commands(lc.start(0.0))
    assert cmd.name == "connect" and lc.phase is Phase.CONNECTING
    now = 0.0
    while lc.exit is None and now < 20:
        lc.command_done(cmd.id, "no HEARTBEAT", now)
        now += 1.0
        cmds = _commands(lc.tick(Tick(now, UNIX0 + now, VehicleState())))
        if cmds:
            cmd = cmds[0]
    assert lc.exit == Exit(EXIT_ERROR, "cannot connect to the vehicle: no HEARTBEAT")
    assert 5.0 <= now <= 8.0


def test_results_of_commands_no_longer_awaited_are_ignored():
    lc = Lifecycle(base_config(), 1, steps=3, go_now=True)
    (cmd,) = _commands(lc.start(0.0))
    assert lc.command_done(cmd.id + 99, None, 0.1) == []
    assert lc.phase is Phase.CONNECTING


def test_phases_map_to_the_published_flight_state():
    lc = Lifecycle(base_config(), 2, steps=2, go_now=True)
    assert lc.flight_state is FlightState.GROUND
    now = _fly_to_ready(lc)
    assert lc.flight_state is FlightState.READY and lc.setpoint == "layer"
    actions = _tick(lc, now + 0.1, mode="GUIDED", armed=True, in_air=True, relative_alt_m=lc.target_alt_m)
    assert lc.phase is Phase.SWARMING and lc.flight_state is FlightState.SWARMING
    assert Log({"event": "phase", "phase": "swarming"}) in actions


def test_steps_fall_on_multiples_of_dt_of_the_unix_clock():
    lc = Lifecycle(base_config(rule={"dt_s": 0.5}), 1, steps=4, go_now=True)
    now = _fly_to_ready(lc)
    fly = dict(mode="GUIDED", armed=True, in_air=True, relative_alt_m=lc.target_alt_m)
    _tick(lc, now, **fly)
    steps = []
    t = now
    while lc.phase is Phase.SWARMING and t < now + 10:
        t += 0.05
        steps += [(a, t) for a in _tick(lc, t, **fly) if isinstance(a, Step)]
    assert [s.k for s, _ in steps] == [0, 1, 2, 3]
    for _, t_step in steps:
        assert ((UNIX0 + t_step) / 0.5) % 1.0 == pytest.approx(0.0, abs=0.11) or \
            ((UNIX0 + t_step) / 0.5) % 1.0 == pytest.approx(1.0, abs=0.11)
    assert lc.phase is Phase.ENDING  # after the fourth step's period: the end action


def test_takeoff_that_never_reaches_the_layer_lands():
    cfg = base_config(timeouts={"takeoff_s": 10.0})
    lc = Lifecycle(cfg, 1, steps=3, go_now=True)
    (connect,) = _commands(lc.start(0.0))
    lc.command_done(connect.id, None, 0.0)
    (take,) = _commands(_tick(lc, 0.1))
    (arm,) = _commands(lc.command_done(take.id, None, 0.2))
    (takeoff,) = _commands(lc.command_done(arm.id, None, 0.3))
    lc.command_done(takeoff.id, None, 0.4)
    actions = []
    for k in range(120):
        actions += _tick(lc, 0.5 + k * 0.1, mode="GUIDED", armed=True, in_air=True, relative_alt_m=1.0)
    assert lc.phase is Phase.ENDING
    assert Log({"event": "failsafe", "kind": "takeoff_timeout", "action": "land"}) in actions
    (land,) = [c for c in _commands(actions) if c.name == "set_mode"]
    assert land.arg == "LAND"
    lc.command_done(land.id, None, 13.0)
    _tick(lc, 14.0, mode="LAND", armed=False, in_air=False)
    assert lc.exit is not None and lc.exit.code == EXIT_FAILSAFE


def test_landed_but_still_armed_is_disarmed_and_a_stuck_landing_times_out():
    cfg = base_config(timeouts={"landing_s": 20.0})
    lc = Lifecycle(cfg, 1, steps=1, go_now=True)
    now = _fly_to_ready(lc)
    (land,) = _commands(lc.signal(now, "SIGTERM"))
    assert land.name == "set_mode" and land.arg == "LAND"
    lc.command_done(land.id, None, now + 0.1)
    assert lc.phase is Phase.LANDING and lc.setpoint == "none"
    disarms = []
    t = now + 0.2
    while lc.exit is None and t < now + 40:
        t += 0.1
        disarms += [c for c in _commands(_tick(lc, t, mode="LAND", armed=True, in_air=False)) if c.name == "disarm"]
    assert len(disarms) == 1  # once, about 3 s after touchdown
    assert lc.exit is not None and lc.exit.code == EXIT_ERROR and "not landed and disarmed" in lc.exit.reason


def test_battery_low_trips_once():
    lc = Lifecycle(base_config(failsafe={"battery_low": "rtl"}), 1, steps=100, go_now=True)
    now = _fly_to_ready(lc)
    actions = lc.tick(Tick(now + 0.1, UNIX0 + now + 0.1, dataclasses.replace(
        _healthy(now + 0.1, mode="GUIDED", armed=True, in_air=True, relative_alt_m=lc.target_alt_m),
        battery_remaining_pct=10.0)))
    assert [c.arg for c in _commands(actions)] == ["RTL"]
    assert lc.phase is Phase.ENDING


def test_takeoff_refused_on_a_retry_while_climbing_counts_as_accepted():
    # The first NAV_TAKEOFF's ACK was lost; the retry is refused because the
    # vehicle is already climbing. The agent carries on to its layer.
    lc = Lifecycle(base_config(timeouts={"retry_s": 1.0}), 1, steps=3, go_now=True)
    (connect,) = _commands(lc.start(0.0))
    lc.command_done(connect.id, None, 0.0)
    (take,) = _commands(_tick(lc, 0.1))
    (arm,) = _commands(lc.command_done(take.id, None, 0.2))
    (takeoff,) = _commands(lc.command_done(arm.id, None, 0.3))
    lc.command_done(takeoff.id, "command NAV_TAKEOFF (22) rejected: FAILED (4)", 1.0)
    climbing = dict(mode="GUIDED", armed=True, in_air=True, relative_alt_m=3.0)
    actions = []
    for k in range(30):
        actions += _tick(lc, 1.1 + 0.1 * k, **climbing)
    assert not [c for c in _commands(actions) if c.name in ("takeoff", "set_mode")]
    assert lc.phase is Phase.TAKEOFF
    _tick(lc, 5.0, **{**climbing, "relative_alt_m": lc.target_alt_m})
    assert lc.phase is Phase.READY


def test_takeoff_refused_on_the_ground_is_retried_within_the_window_then_lands():
    # deliberately changed from "3 tries": a slow or refused take-off is retried for the whole
    # arm window (a CPU-starved link must not turn into a landing), then the end action
    lc = Lifecycle(base_config(timeouts={"retry_s": 1.0, "arm_window_s": 5.0}), 1, steps=3, go_now=True)
    (connect,) = _commands(lc.start(0.0))
    lc.command_done(connect.id, None, 0.0)
    (take,) = _commands(_tick(lc, 0.1))
    (arm,) = _commands(lc.command_done(take.id, None, 0.2))
    (cmd,) = _commands(lc.command_done(arm.id, None, 0.3))
    grounded = dict(mode="GUIDED", armed=True, in_air=False, relative_alt_m=0.0)
    tries, actions, t = 1, [], 0.3
    while t < 20:
        actions = lc.command_done(cmd.id, "command NAV_TAKEOFF (22) rejected: FAILED (4)", t)
        if lc.phase is not Phase.TAKEOFF:
            break
        t += 1.1
        retry = [c for c in _commands(_tick(lc, t, **grounded)) if c.name == "takeoff"]
        assert retry, "a refused take-off on the ground is retried"
        cmd, tries = retry[0], tries + 1
    assert tries >= 5 and 5.0 < t < 7.0
    assert Log({"event": "failsafe", "kind": "takeoff_failed", "action": "land"}) in actions
