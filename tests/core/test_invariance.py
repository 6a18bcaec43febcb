"""Symmetries: agent order does not matter; moving everything moves the result."""

import numpy as np

from shiner_uav.core.fields import ConeField
from shiner_uav.core.params import RuleParams
from shiner_uav.core.rule import Noise
from shiner_uav.sim.simulator import swarm_step

PAPER = RuleParams(c1=0.1, c2_m=0.1, radius_m=0.2, weight=20.0, spacing_m=0.08)


def setup(seed=0, n=150):
    rng = np.random.default_rng(seed)
    positions = rng.uniform(-0.5, 0.5, size=(n, 2))
    noise = Noise(speed=rng.standard_normal((n, 2)), heading=rng.standard_normal((n, 2)))
    return positions, noise


def test_permutation_invariance():
    positions, noise = setup()
    field = ConeField()
    perm = np.random.default_rng(9).permutation(len(positions))
    out = swarm_step(positions, field, PAPER, noise)
    permuted = swarm_step(positions[perm], field, PAPER, Noise(speed=noise.speed[perm], heading=noise.heading[perm]))
    np.testing.assert_allclose(permuted, out[perm], atol=1e-12)


def test_translating_agents_and_field_translates_the_result():
    positions, noise = setup(1)
    shift = np.array([12.5, -7.25])
    out = swarm_step(positions, ConeField(), PAPER, noise)
    moved = swarm_step(positions + shift, ConeField(centre_ne_m=tuple(shift)), PAPER, noise)
    np.testing.assert_allclose(moved, out + shift, atol=1e-9)
