"""`shiner-uav theory`: Fig. 1, the pdf of the 1-D chain of eq. (5)-(8) by numerical integration."""

from __future__ import annotations

import argparse
import json
import math
import os

from shiner_uav.config import UsageError


def register(subparsers) -> None:
    """Add the `theory` sub-command."""
    parser = subparsers.add_parser(
        "theory",
        help="Fig. 1: pdf of the 1-D chain x[t+1] ~ N(x[t], C1^2 (C2+|x[t]|)^2) by grid integration",
        description=(
            "Propagates the chain of eq. (5) from x0 with the Chapman-Kolmogorov equation on a "
            "sinh-spaced grid (no sampling) and reports, for t = 1..steps, P(|x_t| < radius), "
            "E[x_t], the median of |x_t| and the mass lost beyond the grid's edges."
        ),
    )
    parser.add_argument("--x0", type=float, default=5.0, help="start position x_0 (default 5)")
    parser.add_argument("--c1", type=float, default=1.0, help="C1 of eq. (5), > 0 (default 1)")
    parser.add_argument("--c2", type=float, default=0.1, help="C2 of eq. (5), > 0 (default 0.1)")
    parser.add_argument("--steps", type=int, default=3, help="number of steps T, 1..100 (default 3)")
    parser.add_argument(
        "--radius", type=float, default=0.5, help="report P(|x_t| < radius), > 0 (default 0.5)"
    )
    parser.add_argument(
        "--grid-points",
        type=int,
        default=None,
        help="grid cells (default: automatic, 2001..8001, each cell <= sigma/8 wide)",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object to stdout")
    parser.add_argument("--plot", metavar="PATH", help="write the PNG of f_{x_t}, t = 1..steps")
    parser.set_defaults(run=run)


def _check(args: argparse.Namespace) -> None:
    for flag in ("x0", "c1", "c2", "radius"):
        value = getattr(args, flag)
        if not math.isfinite(value):
            raise UsageError(f"--{flag} must be finite, got {value}")
    for flag in ("c1", "c2", "radius"):
        value = getattr(args, flag)
        if value <= 0:
            raise UsageError(f"--{flag} must be > 0, got {value:g}")
    if not 1 <= args.steps <= 100:
        raise UsageError(f"--steps must be in 1..100, got {args.steps}")
    if args.grid_points is not None and not 101 <= args.grid_points <= 20001:
        raise UsageError(f"--grid-points must be in 101..20001, got {args.grid_points}")
    if args.plot:
        folder = os.path.dirname(os.path.abspath(args.plot))
        if not os.path.isdir(folder):
            raise UsageError(f"--plot: directory does not exist: {folder}")


def run(args: argparse.Namespace) -> int:
    """Compute the table (and the plot); print JSON or a short text table."""
    _check(args)
    from shiner_uav.sim.theory import ChainParams, plot_densities, propagate, summary

    try:
        params = ChainParams(x0=args.x0, c1=args.c1, c2=args.c2, steps=args.steps)
        result = propagate(params, args.grid_points)
    except ValueError as exc:
        raise UsageError(f"--x0/--c1/--c2/--steps: {exc}") from None
    table = summary(result, args.radius)
    if args.plot:
        plot_densities(result, args.plot, radius=args.radius)
        table["plot"] = args.plot
    if args.json:
        print(json.dumps(table))
        return 0
    grid = table["grid"]
    print(
        f"1-D chain, x0 = {params.x0:g}, C1 = {params.c1:g}, C2 = {params.c2:g}; "
        f"{grid['cells']} sinh-spaced cells on +-{grid['half_width']:.4g}"
    )
    print(f"{'t':>3}  {'P(|x|<' + format(args.radius, 'g') + ')':>12}  {'E[x]':>10}  "
          f"{'median|x|':>10}  {'lost mass':>10}")
    for k, t in enumerate(table["t"]):
        print(
            f"{t:>3}  {table['mass_within'][k]:>12.6f}  {table['mean'][k]:>10.6g}  "
            f"{table['median_abs'][k]:>10.6g}  {table['lost_mass'][k]:>10.2e}"
        )
    if args.plot:
        print(f"wrote {args.plot}")
    return 0
