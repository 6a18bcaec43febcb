"""The shiner rule, eq. (2)-(4): hammer, heading, sigma, the displacement distribution."""

import math

import numpy as np
import pytest

from shiner_uav.core.params import RuleParams
from shiner_uav.core.rule import Noise, draw_noise, hammer, heading_rad, shiner_step, social_pull, speed_sigma_m

PAPER = RuleParams(c1=0.1, c2_m=0.1, radius_m=0.2, weight=20.0, spacing_m=0.08)


def noise_of(speed, heading):
    return Noise(speed=np.atleast_2d(np.asarray(speed, float)), heading=np.atleast_2d(np.asarray(heading, float)))


def test_hammer_shrinks_long_offsets_by_s():
    out = hammer(np.array([[3.0, 4.0]]), spacing_m=1.0)
    np.testing.assert_allclose(out, [[3.0 * 4 / 5, 4.0 * 4 / 5]])


def test_hammer_reverses_offsets_shorter_than_s():
    out = hammer(np.array([[0.0, 0.5]]), spacing_m=2.0)
    np.testing.assert_allclose(out, [[0.0, -1.5]])


def test_hammer_of_offset_exactly_s_is_zero():
    np.testing.assert_allclose(hammer(np.array([[0.6, 0.8]]), spacing_m=1.0), [[0.0, 0.0]], atol=1e-15)


def test_coincident_neighbour_contributes_zero_without_nan():
    out = hammer(np.zeros((1, 2)), spacing_m=0.08)
    assert np.all(np.isfinite(out)) and np.all(out == 0.0)


def test_coincident_neighbour_adds_no_direction_bias():
    # One agent whose only neighbour sits on it: the heading is angle(Z) alone,
    # so over many draws the headings are uniform (mean resultant ~ 0).
    rng = np.random.default_rng(1)
    n = 20000
    noise = draw_noise(rng, n)
    owner = np.arange(n)
    disp = shiner_step(np.ones(n), owner, np.zeros((n, 2)), PAPER, noise)
    assert np.all(np.isfinite(disp))
    angles = np.arctan2(disp[:, 1], disp[:, 0])
    assert abs(np.mean(np.exp(1j * angles))) < 0.03


def test_coincident_neighbour_still_counts_in_cardinality():
    pull = social_pull(1, np.array([0, 0]), np.array([[0.0, 0.0], [0.18, 0.0]]), spacing_m=0.08)
    np.testing.assert_allclose(pull, [[0.05, 0.0]])


def test_sigma_is_eq3_and_constant_when_environment_off():
    np.testing.assert_allclose(speed_sigma_m(np.array([0.0, 0.4]), PAPER), [0.01, 0.05])
    off = PAPER.with_factors("social")
    np.testing.assert_allclose(speed_sigma_m(np.array([0.0, 0.4]), off), [off.sigma_const_m] * 2)


def test_heading_is_angle_of_weighted_pull_plus_z():
    noise = noise_of([[1, 0]], [[0.5, -0.25]])
    v = heading_rad(np.array([[0.1, 0.2]]), 20.0, noise)
    assert v[0] == pytest.approx(math.atan2(20 * 0.2 - 0.25, 20 * 0.1 + 0.5))


def test_no_neighbours_heading_is_angle_of_z():
    noise = noise_of([[0.3, 0.4]], [[-1.0, 1.0]])
    disp = shiner_step(np.array([0.4]), np.empty(0, int), np.empty((0, 2)), PAPER, noise)
    sigma = 0.1 * (0.1 + 0.4)
    np.testing.assert_allclose(disp, [[sigma * 0.5 * math.cos(3 * math.pi / 4), sigma * 0.5 * math.sin(3 * math.pi / 4)]])


def test_step_length_mean_is_sigma_sqrt_pi_over_2():
    rng = np.random.default_rng(7)
    n = 200_000
    b = 0.3
    disp = shiner_step(np.full(n, b), np.empty(0, int), np.empty((0, 2)), PAPER, draw_noise(rng, n))
    length = np.hypot(disp[:, 0], disp[:, 1])
    sigma = 0.1 * (0.1 + b)
    se = sigma * math.sqrt(2 - math.pi / 2) / math.sqrt(n)
    assert abs(length.mean() - sigma * math.sqrt(math.pi / 2)) < 5 * se
    # chi(2) scaled: E[U^2] = 2 sigma^2
    assert length.__pow__(2).mean() == pytest.approx(2 * sigma**2, rel=0.02)


def test_strong_social_weight_points_at_the_neighbours():
    noise = noise_of([[1.0, 0.0]], [[0.01, 0.01]])
    disp = shiner_step(np.array([1.0]), np.array([0]), np.array([[0.0, 0.19]]), PAPER, noise)
    assert disp[0, 1] > 0 and abs(disp[0, 0]) < 0.05 * abs(disp[0, 1])


def test_social_off_ignores_neighbours():
    noise = noise_of([[1.0, 0.0]], [[1.0, 0.0]])
    off = PAPER.with_factors("env")
    with_nb = shiner_step(np.array([1.0]), np.array([0]), np.array([[0.0, 0.19]]), off, noise)
    without = shiner_step(np.array([1.0]), np.empty(0, int), np.empty((0, 2)), off, noise)
    np.testing.assert_array_equal(with_nb, without)


def test_same_seed_same_result_and_different_seed_different():
    def run(seed):
        rng = np.random.default_rng(seed)
        return shiner_step(np.ones(5), np.array([0, 1]), np.array([[0.1, 0], [-0.1, 0]]), PAPER, draw_noise(rng, 5))

    np.testing.assert_array_equal(run(3), run(3))
    assert not np.array_equal(run(3), run(4))


def test_noise_shape_mismatch_is_an_error():
    with pytest.raises(ValueError, match="noise"):
        shiner_step(np.ones(3), np.empty(0, int), np.empty((0, 2)), PAPER, draw_noise(np.random.default_rng(0), 2))
