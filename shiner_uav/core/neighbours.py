"""Who is whose neighbour: everyone within radius r (inclusive), eq. (4)'s N_i."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def neighbour_pairs(positions_m: np.ndarray, radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Directed pairs (owner, other) of distinct agents at distance <= radius_m.

    positions_m is (N, 2). Each unordered pair appears twice, once per direction.
    Near-linear in N (a k-d tree).
    """
    positions_m = np.asarray(positions_m, dtype=float)
    if len(positions_m) < 2:
        empty = np.empty(0, dtype=np.intp)
        return empty, empty
    pairs = cKDTree(positions_m).query_pairs(radius_m, output_type="ndarray")
    return _both_directions(pairs)


def dense_neighbour_pairs(positions_m: np.ndarray, radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The O(N^2) oracle for neighbour_pairs, kept for tests."""
    positions_m = np.asarray(positions_m, dtype=float)
    diff = positions_m[:, None, :] - positions_m[None, :, :]
    dist = np.sqrt((diff**2).sum(axis=2))
    within = dist <= radius_m
    np.fill_diagonal(within, False)
    i, j = np.nonzero(np.triu(within))
    return _both_directions(np.stack((i, j), axis=1))


def _both_directions(pairs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pairs = pairs.astype(np.intp, copy=False).reshape(-1, 2)
    owner = np.concatenate((pairs[:, 0], pairs[:, 1]))
    other = np.concatenate((pairs[:, 1], pairs[:, 0]))
    return owner, other


def within_radius(own_ne_m: np.ndarray, others_ne_m: np.ndarray, radius_m: float) -> np.ndarray:
    """Boolean mask of the rows of others_ne_m (K, 2) within radius_m of own_ne_m (2,)."""
    others = np.asarray(others_ne_m, dtype=float).reshape(-1, 2)
    diff = others - np.asarray(own_ne_m, dtype=float).reshape(1, 2)
    return np.sqrt((diff**2).sum(axis=1)) <= radius_m


def pair_offsets(positions_m: np.ndarray, owner: np.ndarray, other: np.ndarray) -> np.ndarray:
    """(K, 2) offsets p_other - p_owner for the pairs."""
    return positions_m[other] - positions_m[owner]
