"""The agent's lifecycle and loop on a fake clock, a fake link and an in-memory bus: whole flights
(ArduPilot and PX4), the end of a run (signals, end action, run length), waiting for the swarm."""

from __future__ import annotations

import numpy as np

from shiner_uav.agent.lifecycle import EXIT_OK
from .conftest import base_config, run_async


FULL_FLIGHT = ["connecting", "waiting_healthy", "taking_control", "arming", "takeoff", "ready",
               "swarming", "ending", "landing", "done"]


def _max_gap(times):
    return float(np.max(np.diff(times))) if len(times) > 1 else 0.0


def test_ardupilot_full_flight_ground_to_landing(harness):
    async def main():
        h = harness()
        h.add(1, start_ned=(20.0, 5.0, 0.0), steps=6)
        codes = await h.run_until_done(60)
        link = h.links[1]
        assert codes == {1: EXIT_OK}
        assert h.phases(1) == FULL_FLIGHT
        assert [c[0] for c in link.commands if c[0] != "request_streams"] == ["take_control", "arm", "takeoff",
                                                                           "set_mode"]
        assert link.commands[-1] == ("set_mode", "LAND")
        assert not link.armed and not link.in_air
        steps = h.of(1, "step")
        assert [s["k"] for s in steps] == list(range(6))
        # steps fall dt apart; setpoints re-sent at >= 5 Hz while swarming
        swarm_t0 = next(e["t"] for e in h.events[1] if e.get("phase") == "swarming")
        end_t = next(e["t"] for e in h.events[1] if e.get("phase") == "ending")
        times = [t for t, _ in link.sent if swarm_t0 <= t <= end_t]
        assert _max_gap(times) <= 0.2 + 1e-9
        assert np.allclose(np.diff([s["t"] for s in steps]), 1.0, atol=1e-6)
        exit_ev = h.of(1, "exit")[-1]
        assert exit_ev["code"] == 0

    run_async(main())


def test_px4_streams_setpoints_before_offboard_and_climbs_by_velocity(harness):
    async def main():
        h = harness()
        h.add(2, steps=3, autopilot="px4")
        codes = await h.run_until_done(80)
        link = h.links[2]
        assert codes == {2: EXIT_OK}
        assert h.phases(2) == FULL_FLIGHT
        names = [c[0] for c in link.commands if c[0] != "request_streams"]
        assert names[:2] == ["take_control", "arm"] and "takeoff" not in names
        control_t = next(e["t"] for e in h.events[2] if e.get("phase") == "arming")
        before = [t for t, _ in link.sent if t < control_t]
        assert before and control_t - before[0] >= 1.0 and _max_gap(before) < 0.5
        assert any(v[2] < 0 for _, v in link.sent)  # climbed with velocity setpoints

    run_async(main())


def test_signal_runs_end_action_then_exits(harness):
    async def main():
        h = harness()
        h.add(1, steps=100)
        await h.run_until(lambda: len(h.of(1, "step")) >= 2, 60)
        h.runners[1].request_stop("SIGTERM")
        codes = await h.run_until_done(60)
        assert codes == {1: EXIT_OK}
        assert h.of(1, "failsafe")[-1] == {**h.of(1, "failsafe")[-1], "kind": "signal", "action": "land"}
        assert h.phases(1)[-3:] == ["ending", "landing", "done"] and not h.links[1].armed

    run_async(main())


def test_second_signal_exits_at_once(harness):
    async def main():
        h = harness()
        h.add(1, steps=100)
        await h.run_until(lambda: len(h.of(1, "step")) >= 1, 60)
        h.runners[1].request_stop("SIGINT")
        await h.run(0.2)
        h.runners[1].request_stop("SIGINT")
        codes = await h.run_until_done(1.0)
        assert codes == {1: 130}

    run_async(main())


def test_signal_on_the_ground_exits_without_flying(harness):
    async def main():
        h = harness()
        h.add(1, steps=5, gps_fix=0)  # stuck in waiting_healthy
        await h.run(2.0)
        h.runners[1].request_stop("SIGINT")
        codes = await h.run_until_done(1.0)
        assert codes == {1: EXIT_OK} and not h.links[1].armed

    run_async(main())


def test_end_action_hold_switches_to_loiter_and_exits(harness):
    async def main():
        h = harness(base_config(failsafe={"end_action": "hold"}))
        h.add(1, steps=2)
        codes = await h.run_until_done(60)
        assert codes == {1: EXIT_OK}
        assert h.links[1].commands[-1] == ("set_mode", "LOITER") and h.links[1].armed

    run_async(main())


def test_wait_swarm_waits_for_everyone_then_starts_together(harness):
    async def main():
        h = harness()
        h.add(1, steps=3, start_ned=(0.0, 0.0, 0.0), wait_swarm=2)
        await h.run(25.0)  # alone: hovers at its layer
        assert h.runners[1].lifecycle.phase.value == "ready" and h.of(1, "step") == []
        h.add(2, steps=3, start_ned=(5.0, 0.0, 0.0), wait_swarm=2)
        codes = await h.run_until_done(60)
        assert codes == {1: EXIT_OK, 2: EXIT_OK}
        t1 = [s["t"] for s in h.of(1, "step")]
        t2 = [s["t"] for s in h.of(2, "step")]
        assert np.allclose(t1, t2)
        assert all(s["neighbours"] == 1 for s in h.of(1, "step"))

    run_async(main())


def test_wait_swarm_timeout_starts_anyway(harness):
    async def main():
        h = harness(base_config(timeouts={"wait_swarm_s": 5.0}))
        h.add(1, steps=2, wait_swarm=3)
        codes = await h.run_until_done(60)
        assert codes == {1: EXIT_OK}
        assert any("wait-swarm timeout" in e.get("message", "") for e in h.of(1, "info"))

    run_async(main())


def test_an_unexpected_exception_in_a_command_is_a_failed_command_not_a_hang(harness):
    async def main():
        h = harness()
        h.add(1, steps=2)
        link = h.links[1]
        original = link.set_mode
        calls = []

        async def flaky(mode):
            calls.append(mode)
            if len(calls) == 1:
                raise RuntimeError("backend bug")
            await original(mode)

        link.set_mode = flaky
        codes = await h.run_until_done(60)
        assert codes == {1: EXIT_OK} and calls == ["LAND", "LAND"]
        assert any("RuntimeError: backend bug" in e.get("message", "") for e in h.of(1, "info"))

    run_async(main())


def test_without_steps_or_duration_the_configured_run_length_applies(harness):
    async def main():
        h = harness(base_config(run={"duration_s": 4.0}))
        h.add(1, steps=None)
        assert h.runners[1].lifecycle.duration_s == 4.0 and h.runners[1].lifecycle.steps is None
        codes = await h.run_until_done(60)
        assert codes == {1: EXIT_OK}
        assert len(h.of(1, "step")) == 4  # steps at 0, 1, 2, 3 s of swarming, then the end action

    run_async(main())
