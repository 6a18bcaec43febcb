"""How close a swarm is to the darkest point: median distance and fraction within a radius."""

from __future__ import annotations

from typing import Sequence

import numpy as np


def distances_m(positions_m: np.ndarray, target_ne_m: np.ndarray) -> np.ndarray:
    """Distance of each agent (..., N, 2) to the target point; shape (..., N)."""
    d = np.asarray(positions_m, dtype=float) - np.asarray(target_ne_m, dtype=float)
    return np.hypot(d[..., 0], d[..., 1])


def median_distance_m(positions_m: np.ndarray, target_ne_m: np.ndarray) -> np.ndarray:
    """Median over agents of the distance to the target; shape (...)."""
    return np.median(distances_m(positions_m, target_ne_m), axis=-1)


def fraction_within(positions_m: np.ndarray, target_ne_m: np.ndarray, radius_m: float) -> np.ndarray:
    """Fraction of agents at distance <= radius_m from the target; shape (...)."""
    return np.mean(distances_m(positions_m, target_ne_m) <= radius_m, axis=-1)


def convergence_series(
    histories_m: np.ndarray, target_ne_m: np.ndarray, radii_m: Sequence[float]
) -> dict[str, np.ndarray]:
    """Per-seed, per-step metrics of (seeds, steps + 1, N, 2) histories.

    Returns "median_distance" (seeds, steps + 1) and "fraction_within/<r>" for each radius.
    """
    out = {"median_distance": median_distance_m(histories_m, target_ne_m)}
    for r in radii_m:
        out[f"fraction_within/{r}"] = fraction_within(histories_m, target_ne_m, r)
    return out
