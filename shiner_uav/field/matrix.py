"""The fault matrix: every scenario of configs/field/faults/ flown and judged, one row each, in matrix.md and matrix.json.

A row PASSes when its run's verdict is what the scenario says must happen:
every check ok, except the checks its `verdict_fails` expectation names, which
must fail (the dead bus proves the verdict can fail), and those it says may fail
as a consequence. A scenario that needs a
hook the installed mock or agent does not offer yet (shiner_uav.field.hooks) is
not flown: its row AWAITS that hook. Files whose names start with "_" are bases
for the others, not rows.
"""

from __future__ import annotations

import os
import platform
import time
from pathlib import Path
from typing import Any, Callable

from shiner_uav.config import config_dir
from shiner_uav.field import plan as p
from shiner_uav.field.hooks import Hooks, missing
from shiner_uav.field.output import write_json
from shiner_uav.field.scenario import Scenario, load_scenario

MATRIX_DIR = "faults"


def matrix_scenarios(only: list[str] | None = None) -> list[Scenario]:
    """The matrix's scenarios in name order (`only`: these names, e.g. link-cut, agent-kill)."""
    paths = sorted((config_dir() / "field" / MATRIX_DIR).glob("*.toml"))
    scenarios = [load_scenario(path) for path in paths if not path.name.startswith("_")]
    if only:
        known = {sc.name.split("/")[-1]: sc for sc in scenarios}
        unknown = [n for n in only if n not in known]
        if unknown:
            raise ValueError(f"unknown matrix row(s) {', '.join(unknown)} (known: {', '.join(sorted(known))})")
        scenarios = [known[n] for n in only]
    return scenarios


def row_of(scenario: Scenario, summary: dict[str, Any] | None, awaits: list[str], wall_s: float) -> dict[str, Any]:
    """One row: fault, vehicles, landed, records complete, outcome, expected, PASS / FAIL / AWAITS."""
    spec = scenario.spec
    base = {"scenario": scenario.name, "fault": spec.description, "vehicles": spec.vehicles,
            "expected": spec.must_happen, "wall_s": round(wall_s, 1)}
    if summary is None:
        return {**base, "landed": None, "records_complete": None, "outcome": "not run: awaits " + ", ".join(awaits),
                "result": "AWAITS", "awaits": awaits, "checks": {}}
    verdict = summary["verdict"]
    must_fail = {c for e in spec.expect if isinstance(e, p.ExpectVerdictFails) for c in e.checks + e.may_also_fail}
    failing = [name for name, c in verdict.items() if not c["ok"]]
    wrong = [name for name in failing if name not in must_fail]
    ok = not wrong and verdict["expected"]["ok"]
    if not failing:
        outcome = "all checks passed"
    else:
        outcome = "; ".join(f"{name} FAILED: {verdict[name]['detail']}" for name in failing)
    return {**base, "landed": f"{summary['landed']}/{summary['vehicles']}", "records_complete": verdict["records"]["ok"],
            "outcome": outcome, "result": "PASS" if ok else "FAIL", "awaits": [],
            "checks": {name: c["ok"] for name, c in verdict.items()}, "exit_code": summary["exit_code"],
            "first_failure": summary.get("first_failure"), "out": summary.get("out")}


def run_matrix(out: Path, fly: Callable[[Scenario, Path], dict[str, Any]], hooks: Hooks,
               only: list[str] | None = None, note: Callable[[str], None] = lambda text: None) -> list[dict[str, Any]]:
    """Fly every row (fly(scenario, out_dir) -> summary), write matrix.md and matrix.json into out; the rows."""
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    t0 = time.monotonic()
    for sc in matrix_scenarios(only):
        need = missing(sc.spec, hooks)
        started = time.monotonic()
        if need:
            note(f"{sc.name}: not run, awaits {', '.join(need)}")
            rows.append(row_of(sc, None, need, 0.0))
        else:
            note(f"{sc.name}: flying")
            summary = fly(sc, out / sc.name.split("/")[-1])
            rows.append(row_of(sc, summary, [], time.monotonic() - started))
            note(f"{sc.name}: {rows[-1]['result']} ({rows[-1]['outcome']})")
        write_matrix(out, rows, time.monotonic() - t0)
    return rows


def write_matrix(out: Path, rows: list[dict[str, Any]], wall_s: float) -> None:
    info = {"machine": f"{platform.node()} ({os.cpu_count()} CPUs, {platform.processor() or platform.machine()})",
            "date": time.strftime("%Y-%m-%d %H:%M:%S"), "wall_s": round(wall_s, 1)}
    write_json(out / "matrix.json", {**info, "rows": rows})
    (out / "matrix.md").write_text(matrix_md(rows, info))


def matrix_md(rows: list[dict[str, Any]], info: dict[str, Any]) -> str:
    """The matrix as a Markdown table."""
    passed = sum(r["result"] == "PASS" for r in rows)
    lines = [
        "# Fault matrix", "",
        f"{passed} of {len(rows)} rows pass; {info['date']}, {info['machine']}, {info['wall_s']:.0f} s.", "",
        "| fault | vehicles | landed | records complete | outcome | expected | result |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        rec = "-" if r["records_complete"] is None else ("yes" if r["records_complete"] else "NO")
        lines.append(f"| {r['fault']} (`{r['scenario']}`) | {r['vehicles']} | {r['landed'] or '-'} | {rec} | "
                     f"{_cell(r['outcome'])} | {_cell(r['expected'])} | **{r['result']}** |")
    return "\n".join(lines) + "\n"


def _cell(text: str) -> str:
    return str(text).replace("|", "/").replace("\n", " ")
