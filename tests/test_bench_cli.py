"""`shiner-uav bench sim` runs end to end and prints the documented keys (no timing assertions)."""

from __future__ import annotations

import json
import subprocess
import sys


def _bench(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "shiner_uav.cli", "bench", "sim", *argv],
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_bench_sim_json_has_the_documented_keys():
    proc = _bench("--n", "100", "--n", "1000", "--steps", "2", "--json")
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert [r["n"] for r in report["results"]] == [100, 1000]
    for r in report["results"]:
        assert r["agent_steps_per_s"] > 0
        assert r["steps"] >= 2
        assert set(r["phases_ms"]) >= {"neighbour_pairs", "shiner_step", "draw_noise"}
        # the paper's density: about a dozen neighbours with r = 0.2 (fewer at N = 100: edges)
        assert 7 < r["mean_neighbours"] < 16
    assert report["dense_oracle_ratio_at_1000"] > 0
    assert "affinity" in report["one_core"] or "NUM_THREADS" in report["one_core"]


def test_bench_sim_default_steps_flag_is_accepted_in_text_mode():
    proc = _bench("--n", "200", "--steps", "1", "--min-time", "0", "--no-dense")
    assert proc.returncode == 0, proc.stderr
    assert "agent-steps/s" in proc.stdout and "200" in proc.stdout


def test_bench_bad_flags_give_one_line_error_and_exit_2():
    for argv, flag in ((["--n", "1"], "--n"), (["--steps", "0"], "--steps"), (["--min-time", "-1"], "--min-time")):
        proc = _bench(*argv)
        assert proc.returncode == 2, (argv, proc.stderr)
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and flag in lines[0] and "Traceback" not in proc.stderr
