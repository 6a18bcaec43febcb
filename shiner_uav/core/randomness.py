"""Seeding: one independent random stream per agent, the same in simulation and flight."""

from __future__ import annotations

import numpy as np


def agent_rng(seed: int, agent_id: int) -> np.random.Generator:
    """The generator that agent `agent_id` uses in a run seeded with `seed`."""
    if seed < 0 or agent_id < 0:
        raise ValueError(f"seed and agent id must be >= 0, got {seed} and {agent_id}")
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, agent_id])))
