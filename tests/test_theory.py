"""The 1-D chain of eq. (5)-(8) (Fig. 1): grid integration against Monte Carlo and closed forms."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import scipy.integrate
import pytest
from scipy.stats import norm

from shiner_uav.sim.theory import ChainParams, propagate, summary

RADIUS = 0.5
SAMPLES = 200_000


def monte_carlo(params: ChainParams, samples: int, seed: int) -> list[np.ndarray]:
    """x_1..x_T of the same chain by sampling (an independent check of the grid)."""
    rng = np.random.default_rng(seed)
    x = np.full(samples, params.x0)
    out = []
    for _ in range(params.steps):
        x = x + params.c1 * (params.c2 + np.abs(x)) * rng.standard_normal(samples)
        out.append(x.copy())
    return out


@pytest.fixture(scope="module")
def paper_chain():
    params = ChainParams(x0=5.0, c1=1.0, c2=0.1, steps=3)
    return params, propagate(params)


@pytest.mark.parametrize("params", [ChainParams(), ChainParams(x0=-2.0, c1=0.5, c2=0.3, steps=3)])
def test_grid_matches_monte_carlo_mass_within_mean_and_median(params):
    table = summary(propagate(params), RADIUS)
    for t, x in enumerate(monte_carlo(params, SAMPLES, seed=20240611), start=1):
        p_mc = float(np.mean(np.abs(x) < RADIUS))
        se_p = math.sqrt(max(p_mc * (1 - p_mc), 1e-12) / SAMPLES)
        assert abs(table["mass_within"][t - 1] - p_mc) < 5 * se_p, (t, p_mc)
        se_mean = float(np.std(x)) / math.sqrt(SAMPLES)
        assert abs(table["mean"][t - 1] - float(np.mean(x))) < 5 * se_mean, t
        # median of |x|: SE = sqrt(1/4 / n) / f_|x|(median); a loose 2 % bound suffices here.
        median_mc = float(np.median(np.abs(x)))
        assert table["median_abs"][t - 1] == pytest.approx(median_mc, rel=0.02), t


def test_environment_only_chain_is_a_martingale_while_mass_gathers_at_zero():
    params = ChainParams(x0=5.0, c1=1.0, c2=0.1, steps=8)
    table = summary(propagate(params), RADIUS)
    assert np.allclose(table["mean"], params.x0, rtol=0, atol=1e-9)
    within = np.array(table["mass_within"])
    assert np.all(np.diff(within) > 0), within
    assert within[-1] > 5 * within[0]


def test_first_step_is_the_closed_form_gaussian(paper_chain):
    params, result = paper_chain
    sigma0 = params.c1 * (params.c2 + abs(params.x0))
    z = np.linspace(-20, 30, 501)
    assert np.allclose(result.density(1, z), norm.pdf(z, params.x0, sigma0), rtol=1e-12, atol=1e-15)
    exact = norm.cdf(RADIUS, params.x0, sigma0) - norm.cdf(-RADIUS, params.x0, sigma0)
    assert result.abs_cdf(1, RADIUS) == pytest.approx(exact, rel=1e-12)
    assert result.mean(1) == pytest.approx(params.x0, abs=1e-12)


def test_density_integrates_to_one_and_grid_loses_no_measurable_mass(paper_chain):
    params, result = paper_chain
    assert max(result.lost_mass) < 1e-12
    assert np.allclose(result.grid_mass, 1.0, atol=1e-12)
    # the density of step 3 is a proper pdf: integrate it on a sinh grid out to 10^4
    u = np.linspace(-math.asinh(1e5), math.asinh(1e5), 40001)
    z = 0.1 * np.sinh(u)
    assert scipy.integrate.trapezoid(result.density(3, z), z) == pytest.approx(1.0, abs=1e-5)


def test_grid_refinement_converges(paper_chain):
    params, coarse = paper_chain
    fine = propagate(params, cells=8001)
    for t in (2, 3):
        assert fine.abs_cdf(t, RADIUS) == pytest.approx(coarse.abs_cdf(t, RADIUS), abs=1e-5)
        assert fine.median_abs(t) == pytest.approx(coarse.median_abs(t), abs=1e-4)


def test_grid_resolves_the_local_sigma_everywhere(paper_chain):
    _, result = paper_chain
    assert result.max_cell_width_over_sigma() <= 1 / 8
    assert result.edges[0] == -result.edges[-1]


def _cli(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "shiner_uav.cli", "theory", *argv],
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_cli_json_and_plot(tmp_path):
    png = tmp_path / "fig1.png"
    proc = _cli("--json", "--plot", str(png))
    assert proc.returncode == 0, proc.stderr
    table = json.loads(proc.stdout)
    assert table["t"] == [1, 2, 3]
    for key in ("mass_within", "mean", "median_abs", "lost_mass"):
        assert len(table[key]) == 3
    assert table["mass_within"][0] < table["mass_within"][1] < table["mass_within"][2]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    "argv, flag",
    [
        (["--c1", "0"], "--c1"),
        (["--c2=-0.1"], "--c2"),
        (["--steps", "0"], "--steps"),
        (["--steps", "three"], "--steps"),
        (["--radius", "nan"], "--radius"),
        (["--x0", "inf"], "--x0"),
        (["--grid-points", "5"], "--grid-points"),
        (["--plot", "/nonexistent-dir/fig1.png"], "--plot"),
        (["--c1", "200", "--steps", "100"], "--c1"),
        (["--x0=1e300"], "--x0"),
    ],
)
def test_bad_flags_give_one_line_error_and_exit_2(argv, flag):
    proc = _cli(*argv)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert flag in lines[0] and "Traceback" not in proc.stderr
