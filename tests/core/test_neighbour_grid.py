"""The cell-grid neighbour search (core.neighbours) against the dense oracle, in its corner cases."""

from __future__ import annotations

import numpy as np
import pytest

from shiner_uav.core import neighbours
from shiner_uav.core.neighbours import (
    dense_neighbour_pairs,
    neighbour_pairs,
    pair_offsets,
)


@pytest.fixture(autouse=True, params=["grid", "default"])
def search_path(request, monkeypatch):
    """Every test runs with the grid forced (even for tiny swarms) and with the default choice."""
    if request.param == "grid":
        monkeypatch.setattr(neighbours, "_KDTREE_BELOW", 0)
    return request.param


def as_set(owner, other):
    return set(zip(owner.tolist(), other.tolist()))


def check_against_oracle(points, radius_m):
    owner, other = neighbour_pairs(points, radius_m)
    assert owner.dtype == np.intp and other.dtype == np.intp
    assert len(as_set(owner, other)) == len(owner), "a pair was found twice"
    assert as_set(owner, other) == as_set(*dense_neighbour_pairs(points, radius_m))
    expected = np.asarray(points, dtype=float)[other] - np.asarray(points, dtype=float)[owner]
    assert np.array_equal(pair_offsets(points, owner, other), expected)


def test_many_chunks_equal_the_oracle(monkeypatch):
    monkeypatch.setattr(neighbours, "_CHUNK", 37)
    rng = np.random.default_rng(11)
    check_against_oracle(rng.uniform(-1.5, 1.5, size=(900, 2)), 0.2)


@pytest.mark.parametrize("radius_m", [0.05, 0.1, 0.2])
def test_points_on_cell_boundaries_and_exact_radius(radius_m):
    # lattice spacing r/2: points sit on cell edges, many pairs at exactly r, r*sqrt(2)/2, ...
    g = np.arange(12) * (radius_m / 2)
    check_against_oracle(np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2), radius_m)


@pytest.mark.parametrize(
    "make",
    [
        lambda rng: np.zeros((7, 2)),  # all coincident
        lambda rng: np.column_stack([rng.uniform(0, 3, 300), np.zeros(300)]),  # one line
        lambda rng: np.column_stack([np.full(300, -2.0), rng.uniform(0, 3, 300)]),
        lambda rng: rng.uniform(-1, 1, (400, 2)) + 1e6,  # far from the origin
        lambda rng: rng.uniform(-1e6, 1e6, (300, 2)),  # very sparse: the k-d tree path
        lambda rng: np.repeat(rng.uniform(0, 1, (100, 2)), 3, axis=0),  # triples of duplicates
        lambda rng: rng.integers(0, 10, (300, 2)),  # integer input
        lambda rng: rng.uniform(0, 1, (300, 4))[:, ::2],  # non-contiguous input
    ],
)
def test_degenerate_layouts_equal_the_oracle(make):
    check_against_oracle(make(np.random.default_rng(3)), 0.2)


def test_zero_radius_finds_only_coincident_agents():
    points = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 1e-12]])
    assert as_set(*neighbour_pairs(points, 0.0)) == {(0, 1), (1, 0)}


def test_pairs_come_first_one_way_then_reversed():
    rng = np.random.default_rng(5)
    owner, other = neighbour_pairs(rng.uniform(0, 1, (200, 2)), 0.15)
    half = len(owner) // 2
    assert np.array_equal(owner[:half], other[half:]) and np.array_equal(other[:half], owner[half:])


def test_pair_offsets_leaves_its_input_alone():
    points = np.array([[0.0, 0.0], [0.1, 0.2]])
    before = points.copy()
    out = pair_offsets(points, np.array([0, 1]), np.array([1, 0]))
    assert np.array_equal(points, before)
    assert np.array_equal(out, [[0.1, 0.2], [-0.1, -0.2]])
