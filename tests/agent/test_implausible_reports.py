"""Reports that no real flight produces: own position jumping 50 m (a GPS glitch), a sensor reading the
same to the last digit while the vehicle moves. The agent holds on them, never steps from them, and
lands when they last; on the fake clock, with the fake vehicle's reports through the link's filter."""

from __future__ import annotations

import numpy as np
import pytest

from shiner_uav.agent.lifecycle import EXIT_FAILSAFE, EXIT_OK

from .conftest import run_async


@pytest.mark.parametrize("jump,flag", [((50.0, 0.0), True), ((50.0, 0.0), False), ((1.5, 0.0), True)],
                         ids=["jump-and-flag", "jump-alone", "flag-alone"])
def test_a_gps_glitch_holds_without_a_setpoint_towards_it_then_swarms_on(harness, jump, flag):
    async def main():
        h = harness()
        h.add(1, steps=14, start_ned=(-3.0, 4.0, 0.0))
        await h.run_until(lambda: len(h.of(1, "step")) >= 3, 60)
        link = h.links[1]
        t0 = h.clock.now()
        link.glitch_ne_m, link.glitch_flag = jump, flag
        await h.run(6.0)
        assert h.runners[1].lifecycle.phase.value == "hold"
        during = [v for t, v in link.sent if t0 + 0.2 < t <= h.clock.now()]
        assert during and all(v[:2] == (0.0, 0.0) for v in during)  # held: zero horizontal velocity
        link.glitch_ne_m, link.glitch_flag = None, False
        assert await h.run_until_done(60) == {1: EXIT_OK}
        fs = [f for f in h.of(1, "failsafe") if f["kind"] == "gps_glitch"]
        assert fs and fs[0]["action"] == "hold"
        assert any(e["message"] == "gps_glitch cleared" for e in h.of(1, "info"))
        steps = h.of(1, "step")
        assert len(steps) == 14
        # no step was computed from a jumped position: each is near the last (the vehicle flies < 6 m/s)
        ne = np.array([(s["north_m"], s["east_m"]) for s in steps])
        assert np.hypot(*np.diff(ne, axis=0).T).max() < 6.0

    run_async(main())


def test_a_stuck_sensor_while_the_vehicle_moves_holds_then_lands(harness):
    async def main():
        h = harness()
        h.add(1, steps=60, start_ned=(-20.0, 10.0, 0.0))  # far from the darkest point: it moves
        await h.run_until(lambda: len(h.of(1, "step")) >= 3, 60)
        h.links[1].sensor_stuck = True
        codes = await h.run_until_done(90)
        assert codes == {1: EXIT_FAILSAFE}
        kinds = [(f["kind"], f["action"]) for f in h.of(1, "failsafe") if f["kind"] != "no_neighbours"]
        assert kinds[:2] == [("sensor_stuck", "hold"), ("sensor_stuck", "land")]
        hold = next(f for f in h.of(1, "failsafe") if f["kind"] == "sensor_stuck")
        assert "exactly" in hold["detail"] and "unchanged over" in hold["detail"]
        assert "sensor_stuck" in h.of(1, "exit")[0]["reason"]

    run_async(main())


def test_a_sensor_that_changes_is_never_stuck_however_slowly_and_a_still_vehicle_never_is(harness):
    async def main():
        h = harness()
        # a nearly flat field: the value changes by a millionth per metre, never exactly the same
        h.add(1, steps=25, start_ned=(-20.0, 10.0, 0.0), brightness=lambda ne: 1.0 + 1e-6 * float(np.hypot(*ne)))
        assert await h.run_until_done(90) == {1: EXIT_OK}
        assert not [f for f in h.of(1, "failsafe") if f["kind"] == "sensor_stuck"]

        h2 = harness()
        # a vehicle sitting in the darkest spot reads the same value (0) every time, but it random-walks
        # a few decimetres (sigma = c1 * c2 = 0.1 m a step): it has not moved several metres, not stuck
        h2.add(1, steps=25, brightness=lambda ne: 0.0)
        assert await h2.run_until_done(90) == {1: EXIT_OK}
        assert not [f for f in h2.of(1, "failsafe") if f["kind"] == "sensor_stuck"]

    run_async(main())


def _state(t: float, value: float, north_m: float, **kw):
    from shiner_uav.link.base import VehicleState

    return VehicleState(sensor_value=value, sensor_time_s=t, lat_deg=40.0 + north_m / 111_319.5, lon_deg=-88.0,
                        **kw)


def test_sensor_watch_needs_new_readings_real_positions_and_metres():
    from shiner_uav.agent.sensor_watch import SensorWatch

    w = SensorWatch(5.0)
    for k in range(50):  # one reading ticked 50 times: one reading
        w.update(_state(1.0, 3.0, 0.2 * k))
    assert w.problem is None
    for k in range(2, 40):  # new readings, same value, but the position is a rejected jump
        w.update(_state(float(k), 3.0, 0.5 * k, position_jump_since_s=1.5))
    assert w.problem is None
    w.update(_state(50.0, 3.0, 6.0))
    assert w.problem is not None and "unchanged over 6.0 m" in w.problem
    w.update(_state(51.0, float("nan"), 7.0))  # a NaN is no reading: nothing changes
    assert w.problem is not None
    w.update(_state(52.0, 3.0000001, 7.0))
    assert w.problem is None


def test_sensor_watch_off_at_zero():
    from shiner_uav.agent.sensor_watch import SensorWatch

    w = SensorWatch(0.0)
    for k in range(100):
        w.update(_state(float(k), 3.0, 1.0 * k))
    assert w.problem is None
