"""The fault matrix's CI rows end to end with real processes: a MAVLink link cut and an agent SIGKILL, each asserted."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import psutil


def test_link_cut_and_agent_kill_rows_pass(tmp_path: Path) -> None:
    out = tmp_path / "matrix"
    before = {p.pid for p in psutil.Process().children(recursive=True)}
    proc = subprocess.run(
        [sys.executable, "-m", "shiner_uav.cli", "field", "--matrix", "--only", "link-cut,agent-kill",
         "--out", str(out), "--json", "--quiet"],
        capture_output=True, text=True, timeout=280,
    )
    rows = json.loads(proc.stdout)
    assert proc.returncode == 0, json.dumps(rows, indent=1)[-4000:]
    assert [(r["scenario"], r["result"]) for r in rows] == [("faults/link-cut", "PASS"), ("faults/agent-kill", "PASS")]
    assert json.loads((out / "matrix.json").read_text())["rows"] == rows
    assert "2 of 2 rows pass" in (out / "matrix.md").read_text()
    cut = json.loads((out / "link-cut" / "summary.json").read_text())
    met = {m["expect"].split("(")[0] for m in cut["verdict"]["expected"]["met"] if m["ok"]}
    assert {"autopilot", "failsafe", "record_gap", "fault_hit", "exit"} <= met
    assert cut["records"]["2"]["longest_pause_s"] >= 6.0  # the record shows the gap
    kill = json.loads((out / "agent-kill" / "summary.json").read_text())
    assert kill["killed_agents"] == [2] and kill["gcs_landed"] == [2] and kill["landed"] == 4
    assert {p.pid for p in psutil.Process().children(recursive=True)} - before == set()
