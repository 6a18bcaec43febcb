"""The agent on the cell key scheme (`[bus] cell_m`): it publishes in its cell and hears the cells
within its neighbour radius, so a drone far away costs it nothing."""

from __future__ import annotations

import pytest

from shiner_uav.config import ConfigError

from .conftest import base_config, run_async


def test_agents_on_cells_hear_their_neighbours_and_nothing_from_far_away(harness):
    async def main():
        h = harness(base_config(bus={"cell_m": 25.0}, fence={"kind": "none"}))
        h.add(1, steps=6, start_ned=(0.0, 0.0, 0.0))
        h.add(2, steps=6, start_ned=(10.0, 0.0, 0.0))
        h.add(3, steps=6, start_ned=(300.0, 0.0, 0.0))  # 300 m north: no cell near 1 or 2
        assert await h.run_until_done(120) == {1: 0, 2: 0, 3: 0}
        for i in (1, 2):
            assert all(s["neighbours"] == 1 for s in h.of(i, "step")), i
        assert all(s["neighbours"] == 0 for s in h.of(3, "step"))
        far = h.runners[3]
        assert far.bus.counters["received"] == 0 and far.table.counters["accepted"] == 0  # never delivered
        assert h.runners[1].bus.counters["cells_declared"] >= 9  # a 3 x 3 square of 25 m cells at least

    run_async(main())


def test_a_cell_smaller_than_the_neighbour_radius_is_refused_naming_both():
    with pytest.raises(ConfigError, match=r"`bus.cell_m` = 10 m is smaller than the neighbour radius rule.radius_m = 25 m"):
        base_config(bus={"cell_m": 10.0})
    with pytest.raises(ConfigError, match="bus.cell_m"):
        base_config(bus={"cell_m": -1.0})
