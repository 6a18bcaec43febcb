"""`shiner-uav field`: fly a whole swarm of mock vehicles, one agent process each, judge it, and report.

The exit status is 0 only when every check of the verdict passes (summary.json "verdict"); `--matrix`
flies every fault scenario of configs/field/faults/ and writes matrix.md and matrix.json."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from shiner_uav.config import UsageError


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "field", help="multi-vehicle mock field test: mock vehicles + one agent process per vehicle",
        description=__doc__,
    )
    p.add_argument("--scenario", default="quick", help="NAME (configs/field/NAME.toml, e.g. quick or faults/link-cut) or PATH (default quick)")
    p.add_argument("--vehicles", type=int, help="number of vehicles (default: the scenario's)")
    p.add_argument("--steps", type=int, help="rule steps T (default: the scenario's)")
    p.add_argument("--out", type=Path, help="output directory (default field-out/<scenario>)")
    p.add_argument("--json", action="store_true", help="print the summary JSON alone on stdout (progress on stderr)")
    p.add_argument("--seed", type=int, help="agents' and mocks' seed (default: the scenario's)")
    p.add_argument("--autopilot", choices=("ardupilot", "px4"), help="mock autopilot flavour")
    p.add_argument("--backend", choices=("pymavlink", "mavsdk"), help="agents' MAVLink backend")
    p.add_argument("--mock-processes", type=int, help="run the mock vehicles in K processes")
    p.add_argument("--base-port", type=int, default=0,
                   help="first UDP port (vehicle i uses P+i-1, its GCS link P+N+i-1); default: a free block")
    p.add_argument("--zenoh", choices=("peer", "router"), default=None,
                   help="peer: the agents' own Zenoh mesh; router: one local router, agents as clients "
                        "(default: the scenario's, peer unless it says)")
    p.add_argument("--matrix", action="store_true",
                   help="run the fault matrix (every configs/field/faults/ scenario); write matrix.md and matrix.json "
                        "into --out (default field-out/matrix)")
    p.add_argument("--only", metavar="ROWS", help="with --matrix: only these rows, comma separated (e.g. link-cut,agent-kill)")
    p.add_argument("--secure", action="store_true",
                   help="signed on both MAVLink and Zenoh: a keyring per run in --out/keys, each agent with only its "
                        "own bundle, the ground station with the operator key, every vehicle's MAVLink signing key "
                        "sent with SETUP_SIGNING before its agent starts")
    p.add_argument("--tls", action="store_true",
                   help="with --secure: Zenoh over TLS with mutual authentication and the access control of "
                        "`shiner-uav keys zenoh-config` too (peer mode only)")
    p.add_argument("--animate", action="store_true", help="also write swarm.gif")
    p.add_argument("--progress", action="store_true", help="live progress even when not on a terminal")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(run=run)


def _progress_mode(args: argparse.Namespace, stream: object) -> str:
    if args.quiet:
        return "off"
    if args.progress or stream.isatty():  # type: ignore[attr-defined]
        return "live"
    return "plain"


def run_matrix(args: argparse.Namespace) -> int:
    """`--matrix`: every fault scenario with its own settings, one row each."""
    from shiner_uav.field.hooks import probe
    from shiner_uav.field.matrix import matrix_scenarios, run_matrix as run_rows
    from shiner_uav.field.orchestrator import FieldOptions
    from shiner_uav.field.output import jsonable
    from shiner_uav.field.run import run_field

    for flag in ("vehicles", "steps", "seed", "mock_processes"):
        if getattr(args, flag) is not None:
            raise UsageError(f"--{flag.replace('_', '-')}: the matrix's rows fly their own scenario's settings")
    only = [n.strip() for n in args.only.split(",") if n.strip()] if args.only else None
    try:
        matrix_scenarios(only)
    except ValueError as exc:
        raise UsageError(f"--only: {exc}") from None
    out = args.out or Path("field-out") / "matrix"
    stream = sys.stderr if args.json else sys.stdout
    hooks = probe()

    def fly(scenario, row_out: Path) -> dict:  # type: ignore[no-untyped-def]
        spec = scenario.spec
        opts = FieldOptions(out=row_out, vehicles=spec.vehicles, steps=spec.steps, seed=spec.seed,
                            autopilot=args.autopilot or spec.autopilot, backend=args.backend or spec.backend,
                            mock_processes=spec.mock.processes, progress=_progress_mode(args, stream),
                            progress_stream=stream, hooks=hooks, secure=args.secure, tls=args.tls)
        return run_field(scenario, opts)

    def note(text: str) -> None:
        if not args.quiet:
            print(f"matrix: {text}", file=stream, flush=True)

    rows = run_rows(out, fly, hooks, only, note)
    if args.json:
        print(json.dumps(jsonable(rows), indent=2, allow_nan=False))
    else:
        print((out / "matrix.md").read_text())
        print(f"matrix: {out / 'matrix.md'}  {out / 'matrix.json'}")
    return 0 if rows and all(r["result"] == "PASS" for r in rows) else 1


def run(args: argparse.Namespace) -> int:
    from shiner_uav.field.orchestrator import FieldOptions
    from shiner_uav.field.run import run_field
    from shiner_uav.field.scenario import load_scenario

    if args.tls and not args.secure:
        raise UsageError("--tls needs --secure (the TLS profiles come from the run's keyring)")
    if args.matrix:
        return run_matrix(args)
    if args.only:
        raise UsageError("--only needs --matrix")
    scenario = load_scenario(args.scenario)
    spec = scenario.spec
    for flag, value, low in (("--vehicles", args.vehicles, 1), ("--steps", args.steps, 1),
                             ("--mock-processes", args.mock_processes, 1), ("--base-port", args.base_port, 0)):
        if value is not None and value < low:
            raise UsageError(f"{flag} must be >= {low}, got {value}")
    vehicles = args.vehicles or spec.vehicles
    if args.base_port and not 1024 <= args.base_port <= 65535 - 2 * vehicles:
        raise UsageError(f"--base-port {args.base_port} leaves no room for {2 * vehicles} ports")
    if any(i > vehicles for i in spec.named_sysids()):
        raise UsageError(f"--vehicles {vehicles}: the scenario's faults name a vehicle beyond that")
    if args.zenoh == "peer" and any(j.action.startswith("router") for j in spec.faults.inject):
        raise UsageError("--zenoh peer: the scenario's faults kill and restart the Zenoh router")
    if args.tls and (args.zenoh or spec.zenoh) == "router":
        raise UsageError("--tls: the TLS profiles are peer-to-peer; not with a Zenoh router")
    spec.layout.positions(vehicles)  # fails early if the layout cannot hold them
    out = args.out or Path("field-out") / scenario.name
    stream = sys.stderr if args.json else sys.stdout
    mode = _progress_mode(args, stream)
    opts = FieldOptions(
        out=out, vehicles=vehicles, steps=args.steps or spec.steps,
        seed=spec.seed if args.seed is None else args.seed,
        autopilot=args.autopilot or spec.autopilot, backend=args.backend or spec.backend,
        mock_processes=args.mock_processes or spec.mock.processes, base_port=args.base_port,
        progress=mode, progress_stream=stream, zenoh=args.zenoh, secure=args.secure, tls=args.tls,
    )
    summary = run_field(scenario, opts, animate=args.animate)
    if args.json:
        from shiner_uav.field.output import jsonable

        print(json.dumps(jsonable(summary), indent=2, allow_nan=False))
    else:
        print(f"summary: {out / 'summary.json'}  report: {out / 'report.md'}")
    if summary["exit_code"] != 0:
        print(f"shiner-uav field: {summary['exit_reason']}", file=sys.stderr)
    else:
        print(f"shiner-uav field: {summary['exit_reason']}", file=sys.stderr if args.json else sys.stdout)
    return int(summary["exit_code"])
