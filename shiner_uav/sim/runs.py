"""Seeded batches of simulator runs for a scenario, and their summary."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from shiner_uav.core.params import RuleParams
from shiner_uav.sim.metrics import convergence_series
from shiner_uav.sim.scenario import Scenario
from shiner_uav.sim.simulator import shared_noise, simulate


def seed_rng(seed: int) -> np.random.Generator:
    """The generator of simulator run `seed` (start positions, then every step's noise)."""
    return np.random.default_rng(np.random.SeedSequence([seed, 0x5417E]))


def run_seeds(
    scenario: Scenario, params: RuleParams, n_agents: int, steps: int, seeds: Sequence[int]
) -> np.ndarray:
    """(len(seeds), steps + 1, n_agents, 2) histories, one per seed."""
    runs = []
    for seed in seeds:
        rng = seed_rng(seed)
        start = scenario.spec.init.sample(rng, n_agents)
        runs.append(simulate(start, scenario.field, params, steps, shared_noise(rng, n_agents)))
    return np.stack(runs)


def summarise(histories_m: np.ndarray, target_ne_m: np.ndarray, radii: Sequence[str]) -> dict:
    """JSON-ready summary: final values averaged over seeds, per-step mean/min/max series.

    `radii` are the radius values as the user wrote them; they key the output.
    """
    values = [float(r) for r in radii]
    metrics = convergence_series(histories_m, target_ne_m, values)
    median = metrics["median_distance"]
    within = {text: metrics[f"fraction_within/{v}"] for text, v in zip(radii, values)}
    return {
        "final": {
            "median_distance": float(median[:, -1].mean()),
            "fraction_within": {k: float(v[:, -1].mean()) for k, v in within.items()},
        },
        "series": {
            "step": list(range(median.shape[1])),
            "median_distance": _spread(median),
            "fraction_within": {k: _spread(v) for k, v in within.items()},
        },
    }


def _spread(per_seed: np.ndarray) -> dict[str, list[float]]:
    return {
        "mean": per_seed.mean(axis=0).round(6).tolist(),
        "min": per_seed.min(axis=0).round(6).tolist(),
        "max": per_seed.max(axis=0).round(6).tolist(),
    }
