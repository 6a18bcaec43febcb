"""`shiner-uav sim`: JSON output, plots, and one-line errors for bad flags and config."""

import json
import subprocess
import sys

import pytest


def sim(*args):
    return subprocess.run([sys.executable, "-m", "shiner_uav.cli", "sim", *args], capture_output=True, text=True)


def test_json_has_final_metrics_keyed_by_radius_as_written():
    out = sim("--steps", "20", "--seeds", "2", "--n", "40", "--radius", "0.2", "--radius", "0.10", "--json")
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout)
    assert set(summary["final"]["fraction_within"]) == {"0.2", "0.10"}
    assert 0.0 <= summary["final"]["fraction_within"]["0.2"] <= 1.0
    assert summary["final"]["median_distance"] > 0
    series = summary["series"]
    assert len(series["step"]) == 21
    assert len(series["median_distance"]["mean"]) == 21
    assert len(series["fraction_within"]["0.10"]["max"]) == 21


def test_factors_change_the_outcome():
    both = json.loads(sim("--seeds", "3", "--json").stdout)["final"]["median_distance"]
    env = json.loads(sim("--seeds", "3", "--json", "--factors", "env").stdout)["final"]["median_distance"]
    assert both < env


def test_plot_writes_fig2_and_convergence(tmp_path):
    out = sim("--seeds", "2", "--n", "50", "--plot", str(tmp_path / "plots"))
    assert out.returncode == 0, out.stderr
    for name in ("fig2.png", "convergence.png"):
        assert (tmp_path / "plots" / name).stat().st_size > 10_000


@pytest.mark.parametrize(
    "args, named",
    [
        (["--steps", "many"], "--steps"),
        (["--steps", "0"], "--steps"),
        (["--factors", "neither"], "--factors"),
        (["--radius", "wide"], "--radius"),
        (["--scenario", "no-such-scenario"], "no-such-scenario"),
        (["--stepz", "3"], "--stepz"),
    ],
)
def test_bad_flag_is_one_line_error(args, named):
    out = sim(*args)
    assert out.returncode == 2
    assert "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1
    assert named in out.stderr


@pytest.mark.parametrize(
    "text, named",
    [
        ("agents = 10\nsteps = 5\n[init]\nnorth_m=[0,1]\neast_m=[0,1]\n[rule]\nc1=0.1\nc2_m=0.1\nradius_m=-1\nweight=1\nspacing_m=0.1\n[field]\nkind='cone'\n", "radius_m"),
        ("agents = 10\nsteps = 5\ncolour = 'red'\n", "colour"),
        ("agents = 10\nsteps = [5\n", "malformed TOML"),
        ("agents = 10\nsteps = 5\n[init]\nnorth_m=[0,1]\neast_m=[0,1]\n[rule]\nc1=0.1\nc2_m=0.1\nradius_m=1\nweight=1\nspacing_m=0.1\n[field]\nkind='cone'\nslope=nan\n", "slope"),
    ],
)
def test_bad_scenario_is_one_line_error(tmp_path, text, named):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    out = sim("--scenario", str(path))
    assert out.returncode == 2
    assert "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1
    assert named in out.stderr
