"""The fast neighbour search equals the dense oracle, edges included."""

import numpy as np
import pytest

from shiner_uav.core.neighbours import dense_neighbour_pairs, neighbour_pairs, within_radius


def as_set(owner, other):
    return set(zip(owner.tolist(), other.tolist()))


@pytest.mark.parametrize("seed", range(5))
def test_fast_equals_dense_on_random_points(seed):
    rng = np.random.default_rng(seed)
    points = rng.uniform(-1, 1, size=(400, 2))
    r = 0.15
    assert as_set(*neighbour_pairs(points, r)) == as_set(*dense_neighbour_pairs(points, r))


def test_fast_equals_dense_at_exact_edge_distances():
    # A grid with spacing 0.25: many pairs at exactly r = 0.25 and r = 0.5
    # (representable exactly), which must be inside (inclusive).
    g = np.arange(6) * 0.25
    points = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    for r in (0.25, 0.5):
        fast = as_set(*neighbour_pairs(points, r))
        assert fast == as_set(*dense_neighbour_pairs(points, r))
        assert (0, 1) in fast and (1, 0) in fast


def test_pairs_are_directed_both_ways_and_exclude_self():
    points = np.array([[0.0, 0.0], [0.0, 0.1], [5.0, 5.0]])
    pairs = as_set(*neighbour_pairs(points, 0.2))
    assert pairs == {(0, 1), (1, 0)}


def test_coincident_agents_are_neighbours():
    points = np.zeros((3, 2))
    assert len(as_set(*neighbour_pairs(points, 0.1))) == 6


def test_tiny_swarms():
    for n in (0, 1):
        owner, other = neighbour_pairs(np.zeros((n, 2)), 1.0)
        assert len(owner) == len(other) == 0


def test_within_radius_is_inclusive():
    mask = within_radius(np.array([0.0, 0.0]), np.array([[0.0, 0.25], [0.0, 0.26], [0.0, 0.0]]), 0.25)
    assert mask.tolist() == [True, False, True]
