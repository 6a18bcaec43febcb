"""The operator's commands: a well-defined answer in every phase (pure, made-up states and times),
and through the runner on a fake clock (hold stops within 2 s, resume, land, go with a reference)."""

from __future__ import annotations

import dataclasses

import pytest

from shiner_uav.agent.lifecycle import EXIT_OK, Command, Lifecycle, Log, Phase, Tick
from shiner_uav.core.geodesy import GeoPoint
from shiner_uav.link.base import VehicleState

from .conftest import REFERENCE, base_config, run_async

UNIX0 = 1_700_000_000.25


def _state(now: float, **kw) -> VehicleState:
    base = dict(heartbeat_time_s=now, autopilot="ardupilot", mode="STABILIZE", armed=False, in_air=False,
                gps_fix_type=3, position_time_s=now, lat_deg=REFERENCE.lat_deg, lon_deg=REFERENCE.lon_deg,
                alt_amsl_m=REFERENCE.alt_m, relative_alt_m=0.0, battery_remaining_pct=90.0, sensor_value=1.0,
                sensor_time_s=now)
    base.update(kw)
    return VehicleState(**base)


def _tick(lc: Lifecycle, now: float, ready: int = 1, **kw) -> list:
    return lc.tick(Tick(now, UNIX0 + now, _state(now, **kw), ready))


def _cmds(actions) -> list[Command]:
    return [a for a in actions if isinstance(a, Command)]


def _flying(lc: Lifecycle) -> dict:
    return dict(mode="GUIDED", armed=True, in_air=True, relative_alt_m=lc.target_alt_m)


def at_phase(name: str) -> tuple[Lifecycle, float]:
    """A lifecycle brought to the named phase (go_now for the phases after a go)."""
    ground = name in ("connecting", "waiting_healthy", "waiting_go")
    lc = Lifecycle(base_config(), 1, steps=50, go_now=not ground, wait_swarm=2 if name == "ready" else 1)
    (connect,) = _cmds(lc.start(0.0))
    if name == "connecting":
        return lc, 0.1
    lc.command_done(connect.id, None, 0.1)
    if name == "waiting_healthy":
        _tick(lc, 0.2, gps_fix_type=0)
        return lc, 0.3
    (take,) = _cmds(_tick(lc, 0.2)) or [None]
    if name == "waiting_go":
        assert lc.phase is Phase.WAITING_GO
        return lc, 0.3
    if name == "taking_control":
        return lc, 0.3
    (arm,) = _cmds(lc.command_done(take.id, None, 0.3))
    if name == "arming":
        return lc, 0.4
    (takeoff,) = _cmds(lc.command_done(arm.id, None, 0.4))
    lc.command_done(takeoff.id, None, 0.5)
    if name == "takeoff_ground":
        _tick(lc, 0.6, mode="GUIDED", armed=True)
        return lc, 0.7
    if name == "takeoff_air":
        _tick(lc, 0.6, mode="GUIDED", armed=True, in_air=True, relative_alt_m=3.0)
        return lc, 0.7
    _tick(lc, 1.0, **_flying(lc))
    assert lc.phase is Phase.READY
    if name == "ready":
        return lc, 1.1
    _tick(lc, 1.1, **_flying(lc))
    assert lc.phase is Phase.SWARMING
    if name == "swarming":
        return lc, 1.2
    if name == "hold":
        lc.operator("hold", 1.2)
        return lc, 1.3
    if name in ("ending", "landing"):
        (land,) = _cmds(lc.signal(1.2))
        if name == "landing":
            lc.command_done(land.id, None, 1.3)
        return lc, 1.4
    if name == "failsafe_silent":
        lc.tick(Tick(5.0, UNIX0 + 5.0, dataclasses.replace(_state(5.0, **_flying(lc)), heartbeat_time_s=1.1)))
        assert lc.phase is Phase.FAILSAFE
        return lc, 5.1
    if name == "failsafe_pilot":
        _tick(lc, 1.2, **{**_flying(lc), "mode": "LOITER"})
        assert lc.phase is Phase.FAILSAFE
        return lc, 1.3
    raise ValueError(name)


# phase -> {command: (accepted, words in the detail)}
EXPECTED = {
    "connecting": {"go": (True, "once healthy"), "hold": (True, "on the ground"), "resume": (True, "resumes"),
                   "land": (True, "go cancelled"), "rtl": (True, "nothing to end")},
    "waiting_healthy": {"go": (True, "once healthy (waiting for GPS 3D fix"), "hold": (True, "take-off held"),
                        "resume": (True, "resumes"), "land": (True, "go cancelled"), "rtl": (True, "nothing to end")},
    "waiting_go": {"go": (True, "go: taking off"), "hold": (True, "take-off held"), "resume": (True, "resumes"),
                   "land": (True, "go cancelled"), "rtl": (True, "nothing to end")},
    "taking_control": {"go": (True, "already taking off"), "hold": (True, "stopped on the ground"),
                       "resume": (True, "take-off resumes"), "land": (True, "go cancelled"),
                       "rtl": (True, "nothing to end")},
    "arming": {"go": (True, "already taking off"), "hold": (True, "stopped on the ground"),
               "resume": (True, "take-off resumes"), "land": (True, "go cancelled"),
               "rtl": (True, "nothing to end")},
    "takeoff_ground": {"go": (True, "already taking off"), "hold": (True, "disarming"),
                       "resume": (True, "resumes"), "land": (True, "cancelled"), "rtl": (True, "nothing to end")},
    "takeoff_air": {"go": (True, "already flying (takeoff)"), "hold": (True, "stopped where it is"),
                    "resume": (True, "resuming takeoff"), "land": (True, "landing"), "rtl": (True, "switching to RTL")},
    "ready": {"go": (True, "already flying (ready)"), "hold": (True, "stopped where it is"),
              "resume": (True, "resuming ready"), "land": (True, "landing"), "rtl": (True, "switching to RTL")},
    "swarming": {"go": (True, "already flying (swarming)"), "hold": (True, "stopped where it is"),
                 "resume": (True, "resuming swarming"), "land": (True, "landing"), "rtl": (True, "switching to RTL")},
    "hold": {"go": (False, "send resume"), "hold": (True, "already holding"), "resume": (True, "resuming swarming"),
             "land": (True, "landing"), "rtl": (True, "switching to RTL")},
    "ending": {"go": (False, "a go is not accepted"), "hold": (False, "nothing to hold"),
               "resume": (False, "not holding"), "land": (True, "already landing"), "rtl": (True, "switching to RTL")},
    "landing": {"go": (False, "a go is not accepted"), "hold": (False, "nothing to hold"),
                "resume": (False, "not holding"), "land": (True, "already landing"), "rtl": (True, "switching to RTL")},
    "failsafe_silent": {"go": (False, "autopilot silent"), "hold": (True, "hold when it answers"),
                        "resume": (True, "cancelled"), "land": (True, "landing when it answers"),
                        "rtl": (True, "returning to launch when it answers")},
    "failsafe_pilot": {kind: (False, "a pilot has control (mode LOITER)") for kind in
                       ("go", "hold", "resume", "land", "rtl")},
}
SEQUENCE = ("go", "hold", "resume", "land", "rtl")  # each phase answers the five in this order


@pytest.mark.parametrize("phase", list(EXPECTED))
def test_every_command_has_a_defined_answer_in_every_phase(phase):
    lc, now = at_phase(phase)
    for kind in SEQUENCE:
        accepted, words = EXPECTED[phase][kind]
        got, detail, actions = lc.operator(kind, now)
        assert (got, words in detail) == (accepted, True), (phase, kind, got, detail)
        log = actions[0]
        assert isinstance(log, Log) and log.fields["event"] == "operator" and log.fields["kind"] == kind
        assert "\n" not in detail and lc.exit is None
        now += 0.1


def test_hold_in_flight_streams_zero_and_resume_keeps_the_step_grid():
    lc, now = at_phase("swarming")
    fly = _flying(lc)
    steps = []
    t = now
    for _ in range(25):  # 2.5 s of swarming
        t += 0.1
        steps += [(a.scheduled_s, a.k) for a in _tick(lc, t, **fly) if hasattr(a, "k")]
    accepted, _, _ = lc.operator("hold", t)
    assert accepted and lc.phase is Phase.HOLD and lc.setpoint == "zero" and lc.holding_for == ["operator"]
    for _ in range(50):  # held 5 s: no steps, no landing (an operator's hold has no time limit)
        t += 0.1
        assert not [a for a in _tick(lc, t, **fly) if hasattr(a, "k")]
    assert lc.phase is Phase.HOLD
    lc.operator("resume", t)
    for _ in range(25):
        t += 0.1
        steps += [(a.scheduled_s, a.k) for a in _tick(lc, t, **fly) if hasattr(a, "k")]
    times = [s for s, _ in steps]
    assert [k for _, k in steps] == list(range(len(steps)))  # numbering continues
    grid = times[0]
    assert all(abs((x - grid) - round(x - grid)) < 1e-9 for x in times)  # the same 1 s grid after the hold


def test_go_carries_the_reference_and_its_hard_limits_are_checked_at_once():
    lc, now = at_phase("waiting_go")
    far = GeoPoint(lat_deg=REFERENCE.lat_deg + 0.1, lon_deg=REFERENCE.lon_deg, alt_m=REFERENCE.alt_m)
    accepted, detail, _ = lc.operator("go", now, reference=far)
    assert not accepted and detail.startswith("refused: 11.1 km from the reference point")
    near = GeoPoint(lat_deg=REFERENCE.lat_deg + 0.0005, lon_deg=REFERENCE.lon_deg, alt_m=REFERENCE.alt_m)
    accepted, detail, _ = lc.operator("go", now, reference=near)
    assert accepted and lc.reference == near and lc.reference_source == "go"
    (take,) = _cmds(_tick(lc, now + 0.1))
    assert take.name == "take_control"


def test_go_without_any_reference_is_refused_and_targets_filter():
    lc = Lifecycle(base_config(reference=None), 4)
    lc.start(0.0)
    assert lc.operator("go", 0.1) == (False, "no reference point: set [reference] in the agent config or send one "
                                              "with the go", [])[:2] + (lc.operator("go", 0.1)[2],)
    accepted, detail, actions = lc.operator("hold", 0.2, targets=[1, 2, 3])
    assert (accepted, detail, actions) == (False, "not addressed to sysid 4", [])
    assert lc.operator("dance", 0.3)[0] is False


def test_land_on_the_ground_while_arming_disarms_and_waits_for_a_new_go():
    lc, now = at_phase("arming")
    lc.tick(Tick(now, UNIX0 + now, _state(now, mode="GUIDED", armed=True)))
    accepted, detail, actions = lc.operator("land", now + 0.1)
    assert accepted and [c.name for c in _cmds(actions)] == ["disarm"]
    assert lc.phase is Phase.WAITING_GO and lc.setpoint == "none"
    _tick(lc, now + 1.0)
    assert lc.phase is Phase.WAITING_GO and lc.exit is None  # no go any more: stays on the ground


def test_runner_hold_stops_every_axis_within_two_seconds_then_resume_and_land(harness):
    async def main():
        h = harness(base_config(rule={"c1": 0.5}))
        h.add(1, steps=200)
        h.add(2, steps=200, start_ned=(8.0, 0.0, 0.0))
        await h.run_until(lambda: all(len(h.of(i, "step")) >= 3 for i in (1, 2)), 60)
        t_hold = h.clock.now()
        acks = {i: h.runners[i].operator_command("hold") for i in (1, 2)}
        assert all(a is not None and a.accepted and a.phase == "hold" for a in acks.values())
        await h.run(3.0)
        for i in (1, 2):
            link = h.links[i]
            after = [v for t, v in link.sent if t > t_hold + 1e-9]
            assert after and all(v == (0.0, 0.0, 0.0) for v in after)
            assert min(t for t, _ in link.sent if t > t_hold + 1e-9) - t_hold <= 0.11
            assert abs(link.vel).max() == 0.0  # stopped where it is
        steps_before = len(h.of(1, "step"))
        h.network.block(2)  # the neighbours fall silent: land still ends the flight
        assert h.runners[1].operator_command("resume").accepted
        await h.run(2.5)
        assert len(h.of(1, "step")) > steps_before
        acks = {i: h.runners[i].operator_command("land") for i in (1, 2)}
        assert all(a.accepted and a.detail == "landing" for a in acks.values())
        codes = await h.run_until_done(60)
        assert codes == {1: EXIT_OK, 2: EXIT_OK}
        assert all(not h.links[i].armed and h.links[i].commands[-1] == ("set_mode", "LAND") for i in (1, 2))
        assert all(h.of(i, "exit")[0]["reason"] == "operator land" for i in (1, 2))

    run_async(main())


def test_runner_waits_for_the_operators_go_then_flies(harness):
    async def main():
        h = harness()
        h.add(1, steps=3, go_now=False)
        await h.run(15.0)
        runner = h.runners[1]
        assert runner.lifecycle.phase is Phase.WAITING_GO and not h.links[1].armed
        assert runner.status()["waiting_for"] == ["the operator's go"]
        assert runner.operator_command("go", targets=[2, 3]) is None  # not for us: no acknowledgement
        ack = runner.operator_command("go")
        assert ack.accepted and ack.detail == "go: taking off"
        codes = await h.run_until_done(60)
        assert codes == {1: EXIT_OK}
        assert [e["kind"] for e in h.of(1, "operator")] == ["go"]

    run_async(main())
