"""The agent's lifecycle and loop on a fake clock, a fake link and an in-memory bus: getting into the
air (connect and health timeouts, arm and take-off refused, attaching to a vehicle already armed)."""

from __future__ import annotations

from shiner_uav.agent.lifecycle import EXIT_ERROR, EXIT_FAILSAFE, EXIT_OK
from .conftest import base_config, run_async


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
