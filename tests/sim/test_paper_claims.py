"""The paper's Fig. 2 claims on seeded runs of the vectorised simulator."""

import numpy as np
import pytest

from shiner_uav.sim.metrics import fraction_within, median_distance_m
from shiner_uav.sim.runs import run_seeds
from shiner_uav.sim.scenario import load_scenario

SEEDS = range(6)


@pytest.fixture(scope="module")
def fig2():
    return load_scenario("paper-fig2")


def test_both_factors_gather_at_the_dark_spot_within_70_steps(fig2):
    runs = run_seeds(fig2, fig2.rule.with_factors("both"), 100, 70, SEEDS)
    target = fig2.field.darkest_ne_m
    start = median_distance_m(runs[:, 0], target)
    end = median_distance_m(runs[:, -1], target)
    assert np.all(start > 0.3)
    # every seeded run: the swarm's median agent is within half a radius of
    # the darkest point and nearly everyone within one radius r = 0.2
    assert np.all(end < 0.1)
    assert np.all(fraction_within(runs[:, -1], target, 0.2) >= 0.9)


def test_social_only_does_not_reach_it_in_100_steps(fig2):
    runs = run_seeds(fig2, fig2.rule.with_factors("social"), 100, 100, SEEDS)
    target = fig2.field.darkest_ne_m
    end = median_distance_m(runs[:, -1], target)
    assert end.mean() > 0.15
    assert fraction_within(runs[:, -1], target, 0.2).mean() < 0.7


def test_environment_only_does_not_gather_either(fig2):
    runs = run_seeds(fig2, fig2.rule.with_factors("env"), 100, 70, SEEDS)
    assert median_distance_m(runs[:, -1], fig2.field.darkest_ne_m).mean() > 0.25


def test_same_seed_same_history(fig2):
    a = run_seeds(fig2, fig2.rule, 30, 10, [4])
    b = run_seeds(fig2, fig2.rule, 30, 10, [4])
    np.testing.assert_array_equal(a, b)
