"""`shiner-uav bench sim`: simulator speed at the paper's density, on one core."""

from __future__ import annotations

import argparse
import json

from shiner_uav.config import UsageError

MAX_AGENTS = 2_000_000


def register(subparsers) -> None:
    """Add `bench` with its one target, `sim`."""
    parser = subparsers.add_parser("bench", help="benchmarks (bench sim: simulator agent-steps per second)")
    targets = parser.add_subparsers(dest="target", metavar="TARGET", parser_class=type(parser))
    targets.required = True
    sim = targets.add_parser(
        "sim",
        help="full simulator steps at 100 agents per m^2 (r = 0.2 m: ~12 neighbours), one core",
        description=(
            "Times full simulator steps (noise + neighbour search + rule) for each N at the "
            "paper's density, pinned to one core, and the dense O(N^2) oracle at N = 1000."
        ),
    )
    sim.add_argument(
        "--n", type=int, action="append", metavar="N",
        help="swarm size (repeatable; default 100 1000 10000 100000)",
    )
    sim.add_argument("--steps", type=int, default=20, help="timed steps per size, at least (default 20)")
    sim.add_argument(
        "--min-time", type=float, default=0.3, metavar="S",
        help="keep stepping until S seconds per size have passed (default 0.3)",
    )
    sim.add_argument("--seed", type=int, default=1, help="seed of the start positions and noise (default 1)")
    sim.add_argument("--no-dense", action="store_true", help="skip the dense-oracle comparison at N = 1000")
    sim.add_argument("--all-cores", action="store_true", help="do not pin the process to one core")
    sim.add_argument("--json", action="store_true", help="print one JSON object to stdout")
    sim.set_defaults(run=run)


def _check(args: argparse.Namespace) -> tuple[int, ...]:
    sizes = tuple(args.n) if args.n else None
    for n in sizes or ():
        if not 2 <= n <= MAX_AGENTS:
            raise UsageError(f"--n must be in 2..{MAX_AGENTS}, got {n}")
    if args.steps < 1:
        raise UsageError(f"--steps must be >= 1, got {args.steps}")
    if not 0 <= args.min_time <= 600:
        raise UsageError(f"--min-time must be in 0..600 seconds, got {args.min_time:g}")
    if args.seed < 0:
        raise UsageError(f"--seed must be >= 0, got {args.seed}")
    return sizes


def run(args: argparse.Namespace) -> int:
    """Run the benchmark; print JSON or a table."""
    sizes = _check(args)
    from shiner_uav.bench.sim_bench import DEFAULT_SIZES, run_benchmark

    report = run_benchmark(
        sizes=sizes or DEFAULT_SIZES,
        steps=args.steps,
        seed=args.seed,
        min_time_s=args.min_time,
        dense_n=None if args.no_dense else 1_000,
        limit_cores=not args.all_cores,
    )
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"shiner-uav bench sim: {report['cpu']}; {report['one_core']}")
    print(f"{'N':>8} {'side m':>8} {'steps':>6} {'ms/step':>9} {'agent-steps/s':>14} "
          f"{'ns/agent':>9} {'vs N=1000':>9} {'neighbours':>10}")
    for r in report["results"]:
        vs = r.get("time_per_agent_vs_1000")
        print(
            f"{r['n']:>8} {r['side_m']:>8.3g} {r['steps']:>6} {r['median_step_s'] * 1e3:>9.3f} "
            f"{r['agent_steps_per_s']:>14,.0f} {r['ns_per_agent_step']:>9.1f} "
            f"{'' if vs is None else format(vs, '.2f'):>9} "
            f"{r['mean_neighbours']:>10.1f}"
        )
    if "dense_oracle_ratio_at_1000" in report:
        print(
            f"dense O(N^2) oracle at N = 1000: {report['dense_oracle_step_s_at_1000'] * 1e3:.3f} ms/step, "
            f"{report['dense_oracle_ratio_at_1000']:.1f}x the fast step "
            f"(neighbour search alone: {report['dense_oracle_search_ratio_at_1000']:.1f}x)"
        )
    return 0
