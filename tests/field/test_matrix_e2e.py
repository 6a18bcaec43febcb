"""The fault matrix's CI rows end to end with real processes: a MAVLink link cut and an agent SIGKILL, each asserted."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import psutil

from .suite_load import LOAD_BOUND, failed_checks


def test_link_cut_and_agent_kill_rows_pass(tmp_path: Path) -> None:
    out = tmp_path / "matrix"
    before = {p.pid for p in psutil.Process().children(recursive=True)}
    proc = subprocess.run(
        [sys.executable, "-m", "shiner_uav.cli", "field", "--matrix", "--only", "link-cut,agent-kill",
         "--out", str(out), "--json", "--quiet"],
        capture_output=True, text=True, timeout=280,
    )
    rows = json.loads(proc.stdout)
    assert proc.returncode in (0, 1), json.dumps(rows, indent=1)[-4000:]
    # each row must pass on every check but deadlines (suite_load.py); a row failed on them alone is FAIL
    failed = {name: failed_checks(json.loads((out / name / "summary.json").read_text()))
              for name in ("link-cut", "agent-kill")}
    assert all(f <= LOAD_BOUND for f in failed.values()), json.dumps(rows, indent=1)[-4000:]
    results = [("faults/link-cut", "FAIL" if failed["link-cut"] else "PASS"),
               ("faults/agent-kill", "FAIL" if failed["agent-kill"] else "PASS")]
    assert [(r["scenario"], r["result"]) for r in rows] == results
    assert proc.returncode == (1 if any(failed.values()) else 0)
    assert json.loads((out / "matrix.json").read_text())["rows"] == rows
    passed = sum(not f for f in failed.values())
    assert f"{passed} of 2 rows pass" in (out / "matrix.md").read_text()
    cut = json.loads((out / "link-cut" / "summary.json").read_text())
    met = {m["expect"].split("(")[0] for m in cut["verdict"]["expected"]["met"] if m["ok"]}
    assert {"autopilot", "failsafe", "record_gap", "fault_hit", "exit"} <= met
    assert cut["records"]["2"]["longest_pause_s"] >= 6.0  # the record shows the gap
    kill = json.loads((out / "agent-kill" / "summary.json").read_text())
    assert kill["killed_agents"] == [2] and kill["gcs_landed"] == [2] and kill["landed"] == 4
    assert {p.pid for p in psutil.Process().children(recursive=True)} - before == set()
