"""The agent's lifecycle and loop on a fake clock, a fake link and an in-memory bus:
every transition and every failsafe."""

from __future__ import annotations

import numpy as np

from shiner_uav.agent.lifecycle import EXIT_ERROR, EXIT_FAILSAFE, EXIT_HEARTBEAT, EXIT_OK, EXIT_PILOT
from .conftest import base_config, run_async

FULL_FLIGHT = ["connecting", "waiting_healthy", "taking_control", "arming", "takeoff", "ready",
               "swarming", "ending", "landing", "done"]


def _sends_after(link, t_s):
    return [s for s in link.sent if s[0] > t_s + 1e-9]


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


def test_pilot_mode_change_stops_sending_at_once_then_exit(harness):
    async def main():
        cfg = base_config(failsafe={"pilot_mode_change": "exit"})
        h = harness(cfg)
        h.add(1, steps=50)
        await h.run_until(lambda: len(h.of(1, "step")) >= 3, 60)
        t_pilot = h.clock.now()
        h.links[1].set_mode_by_pilot("LOITER")
        codes = await h.run_until_done(10)
        assert codes == {1: EXIT_PILOT}
        fs = h.of(1, "failsafe")[-1]
        assert fs["kind"] == "pilot_mode_change" and fs["action"] == "exit"
        late = _sends_after(h.links[1], t_pilot + 0.11)
        assert late == []  # stopped within one resend period, never fought the mode

    run_async(main())


def test_pilot_mode_change_wait_then_resume_when_handed_back(harness):
    async def main():
        h = harness()  # pilot_mode_change = "wait"
        h.add(1, steps=8)
        await h.run_until(lambda: len(h.of(1, "step")) >= 2, 60)
        link = h.links[1]
        link.set_mode_by_pilot("LOITER")
        t_pilot = h.clock.now()
        await h.run(5.0)
        assert h.runners[1].lifecycle.phase.value == "failsafe"
        assert _sends_after(link, t_pilot + 0.11) == []
        link.set_mode_by_pilot("GUIDED")  # the pilot hands control back
        codes = await h.run_until_done(60)
        assert codes == {1: EXIT_OK}
        phases = h.phases(1)
        assert phases[phases.index("failsafe") + 1:] == ["ready", "swarming", "ending", "landing", "done"]
        assert len(h.of(1, "step")) == 8

    run_async(main())


def test_pilot_lands_while_agent_waits_exits_pilot(harness):
    async def main():
        h = harness()
        h.add(1, steps=30)
        await h.run_until(lambda: len(h.of(1, "step")) >= 2, 60)
        h.links[1].set_mode_by_pilot("LAND")
        codes = await h.run_until_done(60)
        assert codes == {1: EXIT_PILOT}
        assert h.links[1].mode == "LAND"  # the agent never switched it back

    run_async(main())


def test_position_stale_holds_then_resumes(harness):
    async def main():
        h = harness()
        h.add(1, steps=8)
        await h.run_until(lambda: len(h.of(1, "step")) >= 2, 60)
        link = h.links[1]
        link.position_frozen = True
        await h.run(3.0)
        assert h.runners[1].lifecycle.phase.value == "hold"
        fs = h.of(1, "failsafe")[-1]
        assert fs == {**fs, "kind": "position_stale", "action": "hold"}
        hold_t = next(e["t"] for e in h.events[1] if e.get("phase") == "hold")
        held = [v for t, v in link.sent if t > hold_t + 1e-9]
        assert held and all(v == (0.0, 0.0, 0.0) for v in held)
        link.position_frozen = False
        codes = await h.run_until_done(60)
        assert codes == {1: EXIT_OK}
        assert len(h.of(1, "step")) == 8

    run_async(main())


def test_position_stale_too_long_lands(harness):
    async def main():
        cfg = base_config(timeouts={"hold_then_land_s": 4.0})
        h = harness(cfg)
        h.add(1, steps=30)
        await h.run_until(lambda: len(h.of(1, "step")) >= 2, 60)
        h.links[1].position_frozen = True
        codes = await h.run_until_done(60)
        assert codes == {1: EXIT_FAILSAFE}
        assert [f["action"] for f in h.of(1, "failsafe") if f["kind"] == "position_stale"] == ["hold", "land"]
        assert h.links[1].commands[-1] == ("set_mode", "LAND") and not h.links[1].armed

    run_async(main())


def test_sensor_stale_holds(harness):
    async def main():
        h = harness()
        h.add(1, steps=30)
        await h.run_until(lambda: len(h.of(1, "step")) >= 2, 60)
        h.links[1].sensor_frozen = True
        await h.run(5.0)
        assert h.runners[1].lifecycle.phase.value == "hold"
        assert h.of(1, "failsafe")[-1]["kind"] == "sensor_stale"
        await h.stop()

    run_async(main())


def test_heartbeat_lost_stops_sending_reconnects_and_resumes(harness):
    async def main():
        h = harness()
        h.add(1, steps=8)
        await h.run_until(lambda: len(h.of(1, "step")) >= 2, 60)
        link = h.links[1]
        link.silent = True
        t_lost = h.clock.now()
        await h.run(5.0)
        assert h.runners[1].lifecycle.phase.value == "failsafe"
        assert h.of(1, "failsafe")[-1]["kind"] == "heartbeat_lost"
        # heartbeat_lost_s = 3: detected within 3 s + one tick, nothing sent afterwards
        assert _sends_after(link, t_lost + 3.0 + 0.11) == []
        n_requests = sum(1 for c in link.commands if c[0] == "request_streams")
        link.silent = False
        codes = await h.run_until_done(60)
        assert codes == {1: EXIT_OK}
        assert sum(1 for c in link.commands if c[0] == "request_streams") == n_requests + 1
        assert len(h.of(1, "step")) == 8

    run_async(main())


def test_heartbeats_lost_while_other_messages_arrive_keep_the_agent_flying_and_streaming(harness):
    """30% packet loss drops three HEARTBEATs in a row now and then; the position, GPS and EKF
    reports still arrive: the link is alive, the agent neither stops sending nor reconnects."""
    async def main():
        h = harness()
        h.add(1, steps=12)
        await h.run_until(lambda: len(h.of(1, "step")) >= 2, 60)
        link = h.links[1]
        link.heartbeats_lost = True
        t_lost = h.clock.now()
        n_requests = sum(1 for c in link.commands if c[0] == "request_streams")
        await h.run(6.0)
        assert h.runners[1].lifecycle.phase.value == "swarming"
        assert not [f for f in h.of(1, "failsafe") if f["kind"] == "heartbeat_lost"]
        gaps = np.diff([t for t, _ in link.sent if t >= t_lost])
        assert len(gaps) > 50 and gaps.max() <= 0.11  # the 10 Hz stream never paused
        link.heartbeats_lost = False
        assert await h.run_until_done(60) == {1: EXIT_OK}
        assert sum(1 for c in link.commands if c[0] == "request_streams") == n_requests

    run_async(main())


def test_heartbeat_back_but_mode_changed_hands_off(harness):
    async def main():
        cfg = base_config(failsafe={"pilot_mode_change": "exit"})
        h = harness(cfg)
        h.add(1, steps=30)
        await h.run_until(lambda: len(h.of(1, "step")) >= 2, 60)
        link = h.links[1]
        link.silent = True
        await h.run(4.0)
        link.set_mode_by_pilot("LOITER")
        link.silent = False
        codes = await h.run_until_done(20)
        assert codes == {1: EXIT_PILOT}
        kinds = [f["kind"] for f in h.of(1, "failsafe")]
        assert kinds[-2:] == ["heartbeat_lost", "pilot_mode_change"]

    run_async(main())


def test_heartbeat_never_back_gives_up(harness):
    async def main():
        cfg = base_config(timeouts={"heartbeat_giveup_s": 5.0})
        h = harness(cfg)
        h.add(1, steps=30)
        await h.run_until(lambda: len(h.of(1, "step")) >= 1, 60)
        h.links[1].silent = True
        codes = await h.run_until_done(30)
        assert codes == {1: EXIT_HEARTBEAT}

    run_async(main())


def test_battery_low_lands(harness):
    async def main():
        h = harness()
        h.add(1, steps=30)
        await h.run_until(lambda: len(h.of(1, "step")) >= 2, 60)
        h.links[1].battery_pct = 12.0
        codes = await h.run_until_done(60)
        assert codes == {1: EXIT_FAILSAFE}
        assert h.of(1, "failsafe")[-1] == {**h.of(1, "failsafe")[-1], "kind": "battery_low", "action": "land"}
        assert h.links[1].commands[-1] == ("set_mode", "LAND")

    run_async(main())


def test_battery_low_rtl_and_hold(harness):
    async def main():
        for action, mode in (("rtl", "RTL"), ("hold", "LOITER")):
            h = harness(base_config(failsafe={"battery_low": action}))
            h.add(1, steps=30)
            await h.run_until(lambda: len(h.of(1, "step")) >= 1, 60)
            h.links[1].battery_pct = 5.0
            await h.run(3.0)
            assert ("set_mode", mode) in h.links[1].commands
            if action == "hold":
                assert h.tasks[1].done() and h.tasks[1].result() == EXIT_FAILSAFE
            await h.stop()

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


def test_not_healthy_names_what_is_missing(harness):
    async def main():
        h = harness(base_config(timeouts={"healthy_s": 3.0}))
        h.add(1, steps=5, gps_fix=0)
        codes = await h.run_until_done(10)
        assert codes == {1: EXIT_ERROR}
        assert "GPS" in h.of(1, "exit")[0]["reason"]

    run_async(main())


def test_connect_failure_exits_after_timeout(harness):
    async def main():
        h = harness(base_config(timeouts={"connect_s": 3.0}))
        h.add(1, steps=5)
        h.links[1].silent = True
        codes = await h.run_until_done(20)
        assert codes == {1: EXIT_ERROR}
        assert "connect" in h.of(1, "exit")[0]["reason"]

    run_async(main())


def test_arm_rejected_is_retried_within_the_window_then_exits_with_the_autopilots_reason(harness):
    # deliberately changed from "3 tries 1 s apart": a real autopilot refuses for ~40 s
    async def main():
        h = harness(base_config(timeouts={"arm_window_s": 9.0, "arm_retry_s": 2.0}))
        h.add(1, steps=5)
        link = h.links[1]
        link.reject["arm"] = 4  # MAV_RESULT_FAILED
        link.statustext("PreArm: Gyros inconsistent")
        codes = await h.run_until_done(30)
        assert codes == {1: EXIT_ERROR}
        reason = h.of(1, "exit")[0]["reason"]
        assert reason.startswith("arm failed for 9 s") and "autopilot: PreArm: Gyros inconsistent" in reason
        arms = [c for c in link.commands if c[0] == "arm"]
        assert 4 <= len(arms) <= 6  # every arm_retry_s within the window
        assert not link.armed

    run_async(main())


def test_takeoff_rejected_is_retried_then_lands(harness):
    async def main():
        h = harness(base_config(timeouts={"arm_window_s": 5.0}))
        h.add(1, steps=5)
        h.links[1].reject["takeoff"] = 4
        codes = await h.run_until_done(30)
        assert codes == {1: EXIT_FAILSAFE}
        assert h.of(1, "failsafe")[-1]["kind"] == "takeoff_failed"
        assert sum(1 for c in h.links[1].commands if c[0] == "takeoff") >= 4

    run_async(main())


def test_already_armed_without_no_arm_refuses(harness):
    async def main():
        h = harness()
        h.add(1, steps=5, start_ned=(0.0, 0.0, -12.0), armed=True, mode="GUIDED", no_arm=False)
        codes = await h.run_until_done(10)
        assert codes == {1: EXIT_ERROR} and "--no-arm" in h.of(1, "exit")[0]["reason"]

    run_async(main())


def test_no_arm_attaches_to_a_flying_vehicle(harness):
    async def main():
        h = harness()
        h.add(1, steps=3, start_ned=(0.0, 0.0, -12.0), armed=True, mode="GUIDED")
        codes = await h.run_until_done(40)
        assert codes == {1: EXIT_OK}
        assert "arming" not in h.phases(1) and "takeoff" not in h.phases(1)
        assert not any(c[0] in ("arm", "takeoff") for c in h.links[1].commands)

    run_async(main())


def test_no_arm_on_a_disarmed_vehicle_refuses(harness):
    async def main():
        h = harness()
        h.add(1, steps=3, no_arm=True)
        codes = await h.run_until_done(10)
        assert codes == {1: EXIT_ERROR} and "not armed" in h.of(1, "exit")[0]["reason"]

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


def test_no_fresh_neighbours_carries_on_with_environment_alone(harness):
    async def main():
        h = harness()
        h.add(1, steps=12, start_ned=(0.0, 0.0, 0.0))
        h.add(2, steps=12, start_ned=(4.0, 0.0, 0.0))
        await h.run_until(lambda: len(h.of(1, "step")) >= 3, 60)
        assert h.of(1, "step")[-1]["neighbours"] == 1
        h.network.block(2)  # agent 2 falls silent on the bus
        codes = await h.run_until_done(60)
        assert codes[1] == EXIT_OK
        steps = h.of(1, "step")
        assert steps[-1]["neighbours"] == 0 and len(steps) == 12
        fs = [f for f in h.of(1, "failsafe") if f["kind"] == "no_neighbours"]
        assert fs and fs[-1]["action"] == "environment_only"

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
