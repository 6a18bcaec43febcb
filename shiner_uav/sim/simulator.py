"""The vectorised swarm simulator: all N agents step at once through core.rule.shiner_step."""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from shiner_uav.core.fields import Field
from shiner_uav.core.neighbours import neighbour_pairs, pair_offsets
from shiner_uav.core.params import RuleParams
from shiner_uav.core.randomness import agent_rng
from shiner_uav.core.rule import Noise, draw_noise, shiner_step

NoiseSource = Callable[[int], Noise]
"""Gives the noise for all N agents of one step."""


def shared_noise(rng: np.random.Generator, n: int) -> NoiseSource:
    """Noise for n agents drawn from one generator (fast; for experiments and benchmarks)."""
    return lambda _n: draw_noise(rng, n)


def per_agent_noise(seed: int, agent_ids: Sequence[int]) -> NoiseSource:
    """Noise drawn as each live agent draws it: agent_rng(seed, id), one draw_noise(rng, 1) a step.

    With this source the simulator reproduces, agent by agent, what a swarm of
    `shiner-uav agent --seed seed` processes draws.
    """
    rngs = [agent_rng(seed, i) for i in agent_ids]

    def draw(_n: int) -> Noise:
        parts = [draw_noise(rng, 1) for rng in rngs]
        return Noise(
            speed=np.concatenate([p.speed for p in parts]),
            heading=np.concatenate([p.heading for p in parts]),
        )

    return draw


def swarm_step(positions_m: np.ndarray, field: Field, params: RuleParams, noise: Noise) -> np.ndarray:
    """New (N, 2) positions after one step of eq. (2) for every agent."""
    if params.effective_weight > 0.0:
        owner, other = neighbour_pairs(positions_m, params.radius_m)
        offsets = pair_offsets(positions_m, owner, other)
    else:
        owner, offsets = np.empty(0, dtype=np.intp), np.empty((0, 2))
    brightness = field.brightness(positions_m)
    return positions_m + shiner_step(brightness, owner, offsets, params, noise)


def simulate(
    start_m: np.ndarray,
    field: Field,
    params: RuleParams,
    steps: int,
    noise: NoiseSource,
) -> np.ndarray:
    """(steps + 1, N, 2) positions: the start, then after each step."""
    positions = np.asarray(start_m, dtype=float)
    history = np.empty((steps + 1,) + positions.shape)
    history[0] = positions
    for k in range(steps):
        positions = swarm_step(positions, field, params, noise(len(positions)))
        history[k + 1] = positions
    return history
