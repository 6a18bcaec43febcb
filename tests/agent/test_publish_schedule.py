"""The state publication schedule: right before each step, and at least once a publish period
in between; the step's state takes the place of the scheduled one (not two states a step)."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from tests.agent.conftest import base_config


@pytest.mark.parametrize("dt_s", [0.2, 0.3, 1.0])
def test_one_state_per_period_and_one_at_each_step(harness, dt_s):
    async def main():
        h = harness(base_config(rule={"dt_s": dt_s}))
        sent: list[float] = []
        h.network.taps.append(lambda key, payload: sent.append(h.clock.now()) if key.endswith("/state/1") else None)
        h.add(1, steps=int(round(6.0 / dt_s)))
        await h.run_until_done(90, tick_s=0.01)
        return h, sent

    h, sent = asyncio.run(main())
    steps = [e["t"] for e in h.of(1, "step")]
    t0, t1 = steps[0], steps[-1]
    during = np.array([t for t in sent if t0 - 1e-9 <= t <= t1 + 1e-9])
    period = 1.0 / h.cfg.bus.publish_rate_hz
    assert np.max(np.diff(during)) <= period + 0.011  # never more than a period (one 10 ms tick) apart
    per_period = (t1 - t0) / period
    multiple = abs(dt_s / period - round(dt_s / period)) < 1e-9
    # no doubling at the steps: one state a period (both ends counted), plus the steps' own
    # where the step grid is off the publish grid
    assert len(during) <= per_period + 1.5 + (0 if multiple else len(steps))
    if dt_s == pytest.approx(0.2):
        assert len(during) == len(steps)  # exactly the steps' states: 5 a second, not 10
    for t in steps:  # each step's own state went out at the step time
        assert np.min(np.abs(during - t)) < 1e-9
