"""`shiner-uav sim`: run a scenario for K seeds, print metrics, draw Fig. 2."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from shiner_uav.config import UsageError
from shiner_uav.sim.runs import run_seeds, summarise
from shiner_uav.sim.scenario import load_scenario

FACTORS = ("both", "env", "social")


def register(subparsers) -> None:
    p = subparsers.add_parser("sim", help="run the vectorised swarm simulator on a scenario")
    p.add_argument("--scenario", default="paper-fig2", help="NAME in configs/scenarios/ or a TOML path")
    p.add_argument("--steps", type=int, help="steps per run (default: the scenario's)")
    p.add_argument("--seeds", type=int, help="number of seeded runs (default: the scenario's)")
    p.add_argument("--n", type=int, help="number of agents (default: the scenario's)")
    p.add_argument("--factors", choices=FACTORS, default="both", help="which factors of the rule are on")
    p.add_argument("--radius", action="append", metavar="R", help="radius for fraction_within (repeatable)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--plot", type=Path, metavar="DIR", help="write fig2.png and convergence.png into DIR")
    p.set_defaults(run=run)


def _positive(value: int | None, flag: str) -> None:
    if value is not None and value < 1:
        raise UsageError(f"{flag} must be >= 1, got {value}")


def run(args: argparse.Namespace) -> int:
    for value, flag in ((args.steps, "--steps"), (args.seeds, "--seeds"), (args.n, "--n")):
        _positive(value, flag)
    scenario = load_scenario(args.scenario)
    spec = scenario.spec
    radii = args.radius or [repr(r) for r in spec.radii_m] or [repr(spec.rule.radius_m)]
    for text in radii:
        try:
            ok = math.isfinite(float(text)) and float(text) > 0
        except ValueError:
            ok = False
        if not ok:
            raise UsageError(f"--radius must be a positive number, got {text!r}")
    steps = args.steps or spec.steps
    n = args.n or spec.agents
    seeds = range(args.seeds or spec.seeds)
    target = scenario.field.darkest_ne_m

    histories = run_seeds(scenario, spec.rule.with_factors(args.factors), n, steps, seeds)
    summary = {
        "scenario": scenario.name,
        "agents": n,
        "steps": steps,
        "seeds": len(seeds),
        "factors": args.factors,
        "darkest_ne_m": target.tolist(),
        **summarise(histories, target, radii),
    }
    if args.plot is not None:
        summary["plots"] = [str(p) for p in _write_plots(args.plot, scenario, n, seeds, radii, target)]
    if args.json:
        print(json.dumps(summary))
    else:
        final = summary["final"]
        within = ", ".join(f"{k}: {v:.2f}" for k, v in final["fraction_within"].items())
        print(f"{scenario.name}: {n} agents, {steps} steps, {len(seeds)} seeds, factors {args.factors}")
        print(f"  median distance to the darkest point: {summary['series']['median_distance']['mean'][0]:.3f} -> {final['median_distance']:.3f}")
        print(f"  fraction within radius at the end: {within}")
    return 0


def _write_plots(out: Path, scenario, n: int, seeds, radii, target) -> list[Path]:
    from shiner_uav.sim.plots import plot_convergence, plot_fig2

    out.mkdir(parents=True, exist_ok=True)
    rule = scenario.spec.rule
    social = run_seeds(scenario, rule.with_factors("social"), n, 100, [0])[0]
    both = run_seeds(scenario, rule.with_factors("both"), n, 70, [0])[0]
    box = scenario.spec.init
    extent = 1.1 * max(abs(v) for v in (*box.north_m, *box.east_m))
    panels = {
        "(a) initial": both[0],
        "(b) social only, 100 steps": social[100],
        "(c) both factors, 35 steps": both[35],
        "(d) both factors, 70 steps": both[70],
    }
    fig2 = plot_fig2(panels, target, extent, out / "fig2.png")
    steps = max(100, scenario.spec.steps)
    curves = {
        label: summarise(run_seeds(scenario, rule.with_factors(f), n, steps, seeds), target, radii)
        for f, label in (("both", "both factors"), ("env", "environment only"), ("social", "social only"))
    }
    return [fig2, plot_convergence(curves, radii[0], out / "convergence.png")]
