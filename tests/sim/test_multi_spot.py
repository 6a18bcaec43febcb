"""Several dark spots: the randomness lets the swarm leave a shallow spot for the deepest."""

import numpy as np

from shiner_uav.sim.metrics import fraction_within
from shiner_uav.sim.runs import run_seeds
from shiner_uav.sim.scenario import load_scenario


def test_swarm_leaves_the_shallow_spot_for_the_deep_one():
    scenario = load_scenario("two-spots")
    runs = run_seeds(scenario, scenario.rule, 100, 300, range(4))
    deep = scenario.field.darkest_ne_m
    shallow = np.array([0.0, 0.0])
    np.testing.assert_allclose(deep, [0.6, 0.0], atol=0.02)
    # after 30 steps the swarm sits in the shallow spot, not yet in the deep one
    assert fraction_within(runs[:, 30], shallow, 0.2).mean() > 0.5
    assert fraction_within(runs[:, 30], deep, 0.2).mean() < 0.1
    # by the end nearly all of it has moved on to the deep spot
    assert fraction_within(runs[:, -1], deep, 0.2).mean() > 0.8
