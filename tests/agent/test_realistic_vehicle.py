"""The agent against a vehicle that behaves like a real one (FakeLink on a fake clock): the
ArduCopter cold boot, a GPS loss with frozen positions, DISARM_DELAY during a slow take-off,
the autopilot's own failsafe, an autopilot reboot on the ground, and the hard limits."""

from __future__ import annotations

import numpy as np
import pytest

from shiner_uav.agent.lifecycle import EXIT_FAILSAFE, EXIT_HEARTBEAT, EXIT_LIMIT, EXIT_OK, EXIT_PILOT

from .conftest import base_config, run_async
from .fakes import BOOT_EKF_GPS_S

GROUND = ["connecting", "waiting_healthy", "taking_control", "arming", "takeoff", "ready", "swarming", "ending",
          "landing", "done"]


def test_cold_boot_the_agent_waits_for_the_ekf_and_arms_at_40_s_saying_what_it_waits_for(harness):
    async def main():
        h = harness()
        h.add(1, steps=3, boot_scale=1.0, arm_after_ekf_s=3.0)  # arming refused until ~43 s
        codes = await h.run_until_done(120, tick_s=0.1)
        assert codes == {1: EXIT_OK}
        assert h.phases(1) == GROUND
        link = h.links[1]
        arms = [e for e in h.of(1, "info") if e["message"].startswith("arm failed")]
        assert arms and all("autopilot: PreArm: Need Position Estimate" in e["message"] for e in arms)
        arming_t = next(e["t"] for e in h.events[1] if e.get("phase") == "taking_control")
        takeoff_t = next(e["t"] for e in h.events[1] if e.get("phase") == "takeoff")
        assert BOOT_EKF_GPS_S <= arming_t < BOOT_EKF_GPS_S + 1.0  # healthy only once the EKF uses GPS
        assert BOOT_EKF_GPS_S + 3.0 <= takeoff_t < BOOT_EKF_GPS_S + 6.0
        assert sum(1 for c in link.commands if c[0] == "arm") >= 2
        # a line every few seconds says what it still waits for, in the order the boot gets there
        waits = h.of(1, "waiting")
        assert np.max(np.diff([w["t"] for w in waits if w["phase"] == "waiting_healthy"])) <= 5.0 + 0.1 + 1e-6
        said = [" ".join(w["for"]) for w in waits]
        assert any("GPS 3D fix (fix type 0)" in x and "lat = lon = 0" in x for x in said)
        assert any("EKF position (flags 0x00a7: no absolute horizontal position)" in x and "GPS" not in x
                   for x in said)
        assert any("pre-arm checks" in x for x in said)

    run_async(main())


def test_cold_boot_without_ekf_reports_retries_arming_until_the_autopilot_accepts(harness):
    async def main():
        # no EKF report: healthy at the pre-arm bit (22 s), arming refused with PreArm until 40 s
        h = harness()
        h.add(1, steps=2, boot_scale=1.0, report_ekf=False)
        codes = await h.run_until_done(120, tick_s=0.1)
        assert codes == {1: EXIT_OK}
        arms = [c for c in h.links[1].commands if c[0] == "arm"]
        assert len(arms) >= 8  # every 2 s from ~22 s to 40 s, never giving up
        takeoff_t = next(e["t"] for e in h.events[1] if e.get("phase") == "takeoff")
        assert BOOT_EKF_GPS_S <= takeoff_t < BOOT_EKF_GPS_S + 2.5

    run_async(main())


def test_cold_boot_scaled_down_flies_in_a_few_seconds(harness):
    async def main():
        h = harness()
        h.add(1, steps=2, boot_scale=0.05)
        codes = await h.run_until_done(40)
        assert codes == {1: EXIT_OK}
        assert next(e["t"] for e in h.events[1] if e.get("phase") == "takeoff") < 3.0

    run_async(main())


def test_gps_loss_with_frozen_positions_still_arriving_holds_then_lands(harness):
    async def main():
        h = harness(base_config(timeouts={"hold_then_land_s": 4.0}))
        h.add(1, steps=50)
        await h.run_until(lambda: len(h.of(1, "step")) >= 3, 60)
        link = h.links[1]
        link.gps_lost = True  # GLOBAL_POSITION_INT keeps coming (fresh), with frozen values
        t_lost = h.clock.now()
        codes = await h.run_until_done(60)
        assert codes == {1: EXIT_FAILSAFE}
        gps = [f for f in h.of(1, "failsafe") if f["kind"] == "gps_lost"]
        assert [f["action"] for f in gps] == ["hold", "land"]
        assert "GPS 3D fix (fix type 0)" in gps[0]["detail"]
        hold_t = next(e["t"] for e in h.events[1] if e.get("phase") == "hold")
        assert hold_t - t_lost <= 0.2  # at the next tick, not when the messages stop (they never do)
        assert all(v == (0.0, 0.0, 0.0) for t, v in link.sent if hold_t < t < hold_t + 4.0)
        assert link.commands[-1] == ("set_mode", "LAND") and not link.armed

    run_async(main())


def test_ekf_constant_position_mode_alone_holds(harness):
    async def main():
        h = harness()
        h.add(1, steps=50)
        await h.run_until(lambda: len(h.of(1, "step")) >= 2, 60)
        link = h.links[1]
        link.report_ekf = True
        link.ekf_flags = lambda: 0x0097  # fix still 3D, absolute position flagged, but constant position mode
        await h.run(1.0)
        fs = h.of(1, "failsafe")[-1]
        assert fs["kind"] == "position_stale" and "constant position mode" in fs["detail"]
        assert h.runners[1].lifecycle.phase.value == "hold"
        del link.ekf_flags  # the instance attribute hides the method: back to the healthy flags
        codes = await h.run_until_done(80)
        assert codes == {1: EXIT_OK}

    run_async(main())


def test_disarm_delay_during_a_slow_takeoff_rearms_instead_of_landing(harness):
    async def main():
        h = harness()
        # a CPU-starved link: the first take-off's answer takes 12 s; DISARM_DELAY is 10 s
        h.add(1, steps=2, disarm_delay_s=10.0)
        link = h.links[1]
        link.command_latency_s["takeoff"] = [12.0]
        codes = await h.run_until_done(90)
        assert codes == {1: EXIT_OK}
        assert link.auto_disarms == 1
        assert [c[0] for c in link.commands if c[0] in ("arm", "takeoff")] == ["arm", "takeoff", "arm", "takeoff"]
        assert not [f for f in h.of(1, "failsafe") if f["kind"] in ("pilot_mode_change", "takeoff_failed")]
        assert any("disarmed on the ground before the take-off" in e["message"] for e in h.of(1, "info"))

    run_async(main())


def test_the_autopilots_own_failsafe_is_not_a_pilot(harness):
    async def main():
        h = harness()
        h.add(1, steps=50)
        await h.run_until(lambda: len(h.of(1, "step")) >= 2, 60)
        link = h.links[1]
        link.statustext("EKF Failsafe: changed to LAND Mode")
        link.set_mode_by_pilot("LAND")  # ArduPilot's FS_EKF_ACTION switches the mode
        codes = await h.run_until_done(60)
        assert codes == {1: EXIT_FAILSAFE}
        fs = [f for f in h.of(1, "failsafe") if f["kind"] == "autopilot_failsafe"]
        assert fs and "EKF Failsafe" in fs[0]["detail"]
        assert "the autopilot's failsafe ended the flight" in h.of(1, "exit")[0]["reason"]

    run_async(main())


def test_autopilot_reboot_on_the_ground_asks_for_the_streams_again(harness):
    async def main():
        h = harness()
        h.add(1, steps=2, go_now=False)  # waits on the ground for a go
        await h.run_until(lambda: h.runners[1].lifecycle.phase.value == "waiting_go", 20)
        link = h.links[1]
        asked = len(link.stream_requests)
        link.silent = True
        await h.run(6.0)
        link.silent = False
        await h.run(1.0)
        assert len(link.stream_requests) == asked + 1
        assert h.runners[1].lifecycle.phase.value == "waiting_go"
        await h.stop()

    run_async(main())


def test_autopilot_reboot_mid_flight_ends_with_a_reason_not_a_pilot(harness):
    async def main():
        h = harness()
        h.add(1, steps=50)
        await h.run_until(lambda: len(h.of(1, "step")) >= 2, 60)
        h.links[1].reboot(silent_s=5.0)
        codes = await h.run_until_done(30)
        assert codes == {1: EXIT_HEARTBEAT}
        assert "came back disarmed in STABILIZE after a heartbeat loss (rebooted?)" in h.of(1, "exit")[0]["reason"]
        assert not [f for f in h.of(1, "failsafe") if f["kind"] == "pilot_mode_change"]

    run_async(main())


def test_an_autopilot_reboot_quicker_than_heartbeat_lost_s_is_noticed_and_never_rearmed(harness):
    """Silent for 2 s only (< heartbeat_lost_s): the HEARTBEAT comes back before the agent misses it,
    disarmed in STABILIZE, with none of the streams the agent asked for. A reboot, not a pilot."""
    async def main():
        h = harness()
        h.add(1, steps=50)
        await h.run_until(lambda: len(h.of(1, "step")) >= 2, 60)
        link = h.links[1]
        link.reboot(silent_s=2.0)
        codes = await h.run_until_done(30)
        assert codes == {1: EXIT_HEARTBEAT}
        kinds = [f["kind"] for f in h.of(1, "failsafe")]
        assert "autopilot_reboot" in kinds and "pilot_mode_change" not in kinds and "heartbeat_lost" not in kinds
        assert "rebooted" in h.of(1, "exit")[0]["reason"]
        assert [c[0] for c in link.commands].count("arm") == 1

    run_async(main())


def test_autopilot_reboot_while_arming_starts_over_and_flies(harness):
    async def main():
        h = harness()
        h.add(1, steps=2, boot_scale=0.1)  # a cold boot in a tenth of the time
        link = h.links[1]
        link.command_latency_s["arm"] = [2.0]
        await h.run_until(lambda: h.runners[1].lifecycle.phase.value == "arming", 30)
        link.reboot(silent_s=4.0)
        codes = await h.run_until_done(60)
        assert codes == {1: EXIT_OK}
        phases = h.phases(1)
        assert phases[phases.index("failsafe"):phases.index("failsafe") + 3] == \
            ["failsafe", "waiting_healthy", "taking_control"]
        assert any("came back disarmed in STABILIZE on the ground" in e["message"] for e in h.of(1, "info"))

    run_async(main())


def _refused(harness, cfg, **add):
    async def main():
        h = harness(cfg)
        h.add(add.pop("sysid", 1), steps=2, **add)
        codes = await h.run_until_done(30)
        sysid = next(iter(codes))
        assert codes[sysid] == EXIT_LIMIT
        link = h.links[sysid]
        assert not any(c[0] in ("take_control", "arm", "takeoff") for c in link.commands)
        reason = h.of(sysid, "exit")[0]["reason"]
        assert "\n" not in reason
        return reason

    return run_async(main())


def test_hard_limit_far_from_the_reference_is_refused_naming_the_distance(harness):
    cfg = base_config(fence={"kind": "none"})
    reason = _refused(harness, cfg, start_ned=(2500.0, 0.0, 0.0))
    assert reason.startswith("refused to take control: 2,500 m from the reference point")
    assert "max_distance_m = 1000 m" in reason


def test_hard_limit_layer_above_the_ceiling_is_refused_before_connecting(harness):
    cfg = base_config(layer={"count": 0})  # one layer per sysid: sysid 30 at 10 + 5 * 29 = 155 m
    reason = _refused(harness, cfg, sysid=30)
    assert "sysid 30's altitude layer (155 m above home) is above the ceiling" in reason


def test_hard_limit_outside_the_fence_refuses_instead_of_flying_back(harness):
    cfg = base_config(fence={"kind": "circle", "radius_m": 150.0, "margin_m": 3.0})
    reason = _refused(harness, cfg, start_ned=(200.0, 0.0, 0.0))
    assert "outside the fence (circle) by 53.0 m" in reason


def test_go_now_without_a_reference_uses_its_own_home_and_says_so(harness):
    async def main():
        h = harness(base_config(reference=None))
        h.add(1, steps=3, start_ned=(40000.0, 0.0, 0.0))  # 40 km from where the tests' frame starts
        codes = await h.run_until_done(60)
        assert codes == {1: EXIT_OK}
        said = [e["message"] for e in h.of(1, "info") if "own" in e["message"] or "home" in e["message"]]
        assert said and said[0].startswith("no reference point configured: using this vehicle's home")
        steps = h.of(1, "step")
        assert abs(steps[0]["north_m"]) < 1.0 and abs(steps[0]["east_m"]) < 1.0  # at home: the origin
        assert h.runners[1].status()["reference_source"] == "home"

    run_async(main())


def test_no_reference_and_no_go_waits_on_the_ground_naming_what_is_missing(harness):
    async def main():
        h = harness(base_config(reference=None))
        h.add(1, steps=3, go_now=False)
        await h.run(12.0)
        runner = h.runners[1]
        assert runner.lifecycle.phase.value == "waiting_go" and not h.links[1].armed
        assert h.of(1, "waiting")[-1]["for"] == ["the operator's go"]
        ack = runner.operator_command("go")
        assert ack is not None and not ack.accepted and ack.detail.startswith("no reference point")
        await h.stop()

    run_async(main())


@pytest.mark.parametrize("text", ["EKF variance", None])  # None: the STATUSTEXT was lost on the link
def test_gps_loss_holds_then_follows_the_autopilots_ekf_failsafe_landing(harness, text):
    """ArduCopter's EKF failsafe lands a vehicle about 6 s after a GPS loss (5 s of dead reckoning, then
    1 s of not navigating: ekf_check.cpp), before the agent's own hold_then_land_s: the agent holds, then
    watches that landing as its own and exits with EXIT_FAILSAFE, never as a pilot's take-over."""
    async def main():
        h = harness()
        h.add(1, steps=50)
        await h.run_until(lambda: len(h.of(1, "step")) >= 2, 60)
        link = h.links[1]
        link.gps_lost = True
        await h.run(6.0)
        assert h.runners[1].lifecycle.phase.value == "hold"
        if text:
            link.statustext(text)
        link.set_mode_by_pilot("LAND")
        codes = await h.run_until_done(60)
        assert codes == {1: EXIT_FAILSAFE}
        kinds = [(f["kind"], f["action"]) for f in h.of(1, "failsafe") if f["kind"] != "no_neighbours"]
        assert kinds[0] == ("gps_lost", "hold") and kinds[-1] == ("autopilot_failsafe", "land")
        assert not [k for k, _ in kinds if k == "pilot_mode_change"]
        assert h.phases(1)[-3:] == ["hold", "landing", "done"]
        assert "the autopilot's failsafe ended the flight" in h.of(1, "exit")[0]["reason"]

    run_async(main())


def test_a_pilots_land_while_swarming_is_still_a_pilot(harness):
    async def main():
        h = harness(base_config(failsafe={"pilot_mode_change": "exit"}))
        h.add(1, steps=50)
        await h.run_until(lambda: len(h.of(1, "step")) >= 2, 60)
        h.links[1].set_mode_by_pilot("LAND")  # no failsafe text, the position is fine: a pilot
        codes = await h.run_until_done(30)
        assert codes == {1: EXIT_PILOT}

    run_async(main())
