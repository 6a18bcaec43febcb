"""The agent's lifecycle and loop on a fake clock, a fake link and an in-memory bus: every failsafe
in flight (the pilot's mode change, stale position or sensor, heartbeat lost, battery low, no
neighbours)."""

from __future__ import annotations

import numpy as np

from shiner_uav.agent.lifecycle import EXIT_FAILSAFE, EXIT_HEARTBEAT, EXIT_OK, EXIT_PILOT
from .conftest import base_config, run_async


def _sends_after(link, t_s):
    return [s for s in link.sent if s[0] > t_s + 1e-9]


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
