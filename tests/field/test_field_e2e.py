"""The quick scenario end to end with real processes: mock-vehicle, six `shiner-uav agent`s, Zenoh, MAVLink.

The mock boots as a real ArduCopter does from cold (about 40 s before arming once the mock's
realistic boot has landed): this is the test on the real timeline, judged on every check (step
deadlines by .ci/run's own quick run, alone on the machine)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import psutil

from .suite_load import LOAD_BOUND, failed_checks


def test_quick_scenario_flies_lands_and_converges(tmp_path: Path) -> None:
    out = tmp_path / "quick"
    before = {p.pid for p in psutil.Process().children(recursive=True)}
    proc = subprocess.run(
        [sys.executable, "-m", "shiner_uav.cli", "field", "--scenario", "quick", "--out", str(out), "--json"],
        capture_output=True, text=True, timeout=280,
    )
    assert proc.returncode in (0, 1), proc.stderr[-3000:]
    summary = json.loads(proc.stdout)  # the summary JSON alone on stdout
    failed = failed_checks(summary)  # every check must pass but deadlines (suite_load.py)
    assert failed <= LOAD_BOUND, (summary["verdict"], proc.stderr[-3000:])
    assert proc.returncode == (1 if failed else 0)
    assert summary == json.loads((out / "summary.json").read_text())
    assert summary["vehicles"] == 6
    assert summary["landed"] == 6
    assert summary["guided_timeouts"] == 0
    assert summary["median_distance_end_m"] < summary["median_distance_start_m"]
    assert summary["exit_reason"].startswith("deadlines" if failed else "ok")
    assert set(summary["verdict"]) == {"completed", "landed", "failsafes", "neighbours", "converged", "deadlines",
                                       "records", "expected", "commands"}  # the go and the land went through the ground station
    assert summary["verdict"]["commands"]["ok"]
    assert summary["verdict"]["deadlines"]["threshold"] == 0.05
    assert summary["verdict"]["neighbours"]["threshold"] == 3.5
    lo, hi = summary["verdict"]["converged"]["threshold"]
    assert lo <= summary["median_distance_end_m"] <= hi
    assert summary["positions_source"] == "truth"
    # the operator's land goes out once the slowest agent reported step T - 1 = 11; agents that
    # took off a little earlier may fly a step or more (up to 3) before it arrives, never fewer, and
    # every step flown is in both the agent's record and its log
    records = summary["records"].values()
    assert all(r["problems"] == [] and 12 <= r["record_steps"] <= 15 for r in records), summary["records"]
    assert all(r["log_steps"] == r["record_steps"] for r in records), summary["records"]
    assert summary["steps_reported"] == sum(r["record_steps"] for r in records)
    assert set(summary["fraction_within"]) == {"5", "10", "15"}
    assert summary["sim_envelope"]["seeds"] == 401
    for name in ("report.md", "snapshots.png", "convergence.png", "tracks.png", "agent.toml", "mock/truth-0.csv",
                 "mock/events-0.jsonl", "agents/1/agent.log"):
        assert (out / name).is_file(), name
    assert list((out / "agents" / "6").glob("*.tlog"))
    assert {p.pid for p in psutil.Process().children(recursive=True)} - before == set()
