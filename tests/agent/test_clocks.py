"""Clocks: steps and staleness on the monotonic clock, bus stamps on GPS time; a companion
whose unix clock is seconds off (or steps back) still flies with its neighbours, in step."""

from __future__ import annotations

import numpy as np

from shiner_uav.agent.clocks import ClockOffset

from .conftest import run_async


def _two(harness, offset_s: float, *, system_time: bool = True, rx_loss: float = 0.0):
    async def main():
        h = harness()
        h.add(1, steps=8, wait_swarm=2, system_time=system_time, rx_loss=rx_loss)
        h.add(2, steps=8, wait_swarm=2, start_ned=(5.0, 0.0, 0.0), unix_offset_s=offset_s,
              system_time=system_time, rx_loss=rx_loss)
        codes = await h.run_until_done(80)
        assert codes == {1: 0, 2: 0}
        return h

    return run_async(main())


def test_a_companion_clock_5_s_off_still_uses_its_neighbours_and_steps_with_them(harness):
    for offset_s in (5.0, -5.4):
        h = _two(harness, offset_s)
        for i in (1, 2):
            steps = h.of(i, "step")
            assert len(steps) == 8 and all(s["neighbours"] == 1 for s in steps), (offset_s, i)
            # at most the payload heard before this agent's first SYSTEM_TIME (before GPS time)
            assert h.runners[i].table.counters["implausible"] <= 1
        # the step instants agree although one clock is 5.4 s (not a whole number of dt) off
        np.testing.assert_allclose([s["t"] for s in h.of(1, "step")], [s["t"] for s in h.of(2, "step")], atol=1e-6)
        offset = h.runners[2].clock_offset.offset_s
        assert offset is not None and abs(offset + offset_s) < 1e-6
        said = [e for e in h.of(2, "info") if "clock" in e["message"]]
        assert said and f"{offset_s:+.1f} s off the autopilot's GPS time" in said[0]["message"]


def test_unix_clock_stepping_back_mid_flight_changes_nothing_in_the_step_schedule(harness):
    async def main():
        h = harness()
        h.add(1, steps=10, system_time=False)
        runner = h.runners[1]
        await h.run_until(lambda: len(h.of(1, "step")) >= 3, 60)
        base = runner.unix_time
        runner.unix_time = lambda: base() - 3600.0  # NTP steps the clock back an hour
        codes = await h.run_until_done(60)
        assert codes == {1: 0}
        times = [s["t"] for s in h.of(1, "step")]
        assert len(times) == 10
        np.testing.assert_allclose(np.diff(times), 1.0, atol=1e-6)

    run_async(main())


def test_bus_receive_loss_fault_drops_payloads_seeded(harness):
    # --fault-bus-rx-loss (applied by the bus, open_bus(rx_loss=...)): every payload dropped means
    # no neighbour at all (and the wait-swarm timeout starts them alone); half of them is seeded,
    # so two runs drop the same ones
    async def deaf():
        from .conftest import base_config

        h = harness(base_config(timeouts={"wait_swarm_s": 3.0}))
        h.add(1, steps=3, rx_loss=1.0)
        h.add(2, steps=3, rx_loss=1.0, start_ned=(5.0, 0.0, 0.0))
        assert await h.run_until_done(80) == {1: 0, 2: 0}
        return h

    h = run_async(deaf())
    for i in (1, 2):
        assert all(s["neighbours"] == 0 for s in h.of(i, "step"))
        assert h.runners[i].bus.counters["rx_dropped"] > 0 and h.runners[i].table.counters["accepted"] == 0
    halves = [_two(harness, 0.0, rx_loss=0.5) for _ in range(2)]
    dropped = [[r.runners[i].bus.counters["rx_dropped"] for i in (1, 2)] for r in halves]
    accepted = [[r.runners[i].table.counters["accepted"] for i in (1, 2)] for r in halves]
    assert dropped[0] == dropped[1] and accepted[0] == accepted[1]
    assert all(d > 0 for d in dropped[0]) and all(a > 0 for a in accepted[0])


def test_clock_offset_is_the_median_of_recent_samples():
    est = ClockOffset(samples=5)
    assert est.offset_s is None and est.swarm_unix(100.0) == 100.0
    for diff in (5.0, 5.01, 4.99, 30.0, 5.0):  # one late sample (a stalled loop) does not move it
        est.offer(1000.0 + diff, 1000.0)
    assert est.offset_s == 5.0 and est.swarm_unix(10.0) == 15.0
