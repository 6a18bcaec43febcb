"""Scale benchmark of the field test: `python -m shiner_uav.field.bench [--sizes 10,25,50,100]`.

Runs `shiner-uav field` (every agent its own process, as on real drones) with
each vehicle count and prints one table row per run: wall time of the
swarming phase against the real time it stands for (steps x dt), CPU seconds
and peak resident memory in total and per vehicle (psutil over every child
process), the CPU cores the swarm kept busy while stepping, step-deadline
misses, the autopilots' guided timeouts, and the age of the neighbour states
the rule used (p50/p99). Target: 100 vehicles on 2 cores with zero guided
timeouts and under 1% deadline misses. `--zenoh router` runs one local Zenoh
router with the agents as clients instead of the agents' own peer mesh (on
one 2-core machine the mesh's N^2/2 sessions, not the rule, are what 100
agents cannot afford).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

from shiner_uav.field.orchestrator import FieldOptions
from shiner_uav.field.output import jsonable
from shiner_uav.field.run import run_field
from shiner_uav.field.scenario import load_scenario

COLUMNS = [
    ("N", "{vehicles}"),
    ("exit", "{exit_code}"),
    ("wall s", "{wall_s:.0f}"),
    ("swarm wall/real s", "{swarm_wall_s:.1f}/{real_time_s:.0f}"),
    ("CPU s", "{cpu_s_total:.0f}"),
    ("CPU s/veh", "{cpu_s_per_vehicle:.2f}"),
    ("swarm cores", "{swarming_cpu_cores:.2f}"),
    ("cores/veh", "{swarming_cpu_cores_per_vehicle:.4f}"),
    ("RSS MB", "{rss_peak_mb_total:.0f}"),
    ("MB/agent", "{rss_peak_mb_per_agent:.0f}"),
    ("deadline misses", "{step_deadline_misses}/{steps_reported} ({miss_pct:.2f}%)"),
    ("guided timeouts", "{guided_timeouts}"),
    ("nbr age p50/p99 ms", "{age_p50_ms:.0f}/{age_p99_ms:.0f}"),
    ("landed", "{landed}/{vehicles}"),
]


def row(summary: dict[str, Any]) -> dict[str, Any]:
    """The table's figures from one summary (missing ones as NaN)."""
    res = summary.get("resources", {})
    age = summary.get("neighbour_age_s", {})
    nan = float("nan")

    def num(v: Any) -> float:
        return nan if v is None else float(v)

    return {
        "vehicles": summary["vehicles"], "exit_code": summary["exit_code"],
        "wall_s": num(summary.get("timings_s", {}).get("wall_s")),
        "swarm_wall_s": num(summary.get("swarm_wall_s")), "real_time_s": num(summary.get("real_time_s")),
        "cpu_s_total": num(res.get("cpu_s_total")), "cpu_s_per_vehicle": num(res.get("cpu_s_per_vehicle")),
        "swarming_cpu_cores": num(res.get("swarming_cpu_cores")),
        "swarming_cpu_cores_per_vehicle": num(res.get("swarming_cpu_cores_per_vehicle")),
        "rss_peak_mb_total": num(res.get("rss_peak_mb_total")),
        "rss_peak_mb_per_agent": num(res.get("rss_peak_mb_per_agent")),
        "step_deadline_misses": summary["step_deadline_misses"], "steps_reported": summary["steps_reported"],
        "miss_pct": 100.0 * summary["step_deadline_misses"] / max(1, summary["steps_reported"]),
        "guided_timeouts": summary["guided_timeouts"],
        "age_p50_ms": 1000 * num(age.get("p50")), "age_p99_ms": 1000 * num(age.get("p99")),
        "landed": summary["landed"], "exit_reason": summary["exit_reason"],
    }


def table(rows: list[dict[str, Any]]) -> str:
    """A Markdown table of the rows."""
    head = "| " + " | ".join(name for name, _ in COLUMNS) + " |"
    sep = "|" + "|".join("---" for _ in COLUMNS) + "|"
    body = ["| " + " | ".join(fmt.format(**r) for _, fmt in COLUMNS) + " |" for r in rows]
    return "\n".join([head, sep] + body)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m shiner_uav.field.bench", description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", default="10,25,50,100", help="vehicle counts, comma separated")
    p.add_argument("--scenario", default="bench")
    p.add_argument("--steps", type=int, help="rule steps (default: the scenario's)")
    p.add_argument("--mock-processes", type=int, default=0, help="mock processes (default: one per 25 vehicles)")
    p.add_argument("--out", type=Path, default=Path("field-out/bench"))
    p.add_argument("--backend", choices=("pymavlink", "mavsdk"), default="pymavlink")
    p.add_argument("--zenoh", choices=("peer", "router"), default="peer", help="see shiner-uav field --zenoh")
    p.add_argument("--json", action="store_true", help="print the rows as JSON instead of a table")
    args = p.parse_args(argv)
    try:
        sizes = [int(s) for s in args.sizes.split(",") if s.strip()]
    except ValueError:
        p.error(f"--sizes must be comma-separated integers, got {args.sizes!r}")
    if not sizes or min(sizes) < 1:
        p.error("--sizes must list counts >= 1")
    scenario = load_scenario(args.scenario)
    rows = []
    print(f"field bench: {scenario.name}, sizes {sizes}, {os.cpu_count()} CPUs", file=sys.stderr)
    for n in sizes:
        opts = FieldOptions(
            out=args.out / f"n{n}", vehicles=n, steps=args.steps or scenario.spec.steps, seed=scenario.spec.seed,
            autopilot=scenario.spec.autopilot, backend=args.backend,
            mock_processes=args.mock_processes or max(1, (n + 24) // 25), progress="plain",
            progress_stream=sys.stderr, zenoh=args.zenoh,
        )
        summary = run_field(scenario, opts)
        rows.append(row(summary))
        print(f"field bench: N={n}: {summary['exit_reason']}", file=sys.stderr)
        (args.out / "bench.json").write_text(json.dumps(jsonable(rows), indent=2))
    if args.json:
        print(json.dumps(jsonable(rows), indent=2))
    else:
        print(table(rows))
    return 0 if all(r["exit_code"] == 0 for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
