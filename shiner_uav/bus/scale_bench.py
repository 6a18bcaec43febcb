"""Neighbour traffic and cost at scale, per Zenoh topology: `python -m shiner_uav.bus.scale_bench`.

For each size N, topology and key scheme it runs N simulated agents spread over --processes
worker processes (`shiner_uav.bus.scale_worker`; each holds its agents on one shared Zenoh
session, host mode, or one session per agent with --sessions per-agent). Agents start
uniformly on a square at the paper's density (100 vehicles on 100 m x 100 m: side
10 sqrt(N) m), fly straight at --speed and bounce off its sides, publish 5 Hz states
(set_position, publish) and offer every state they receive to their own NeighbourTable
(the agent's own per-message work). Over a --window after a --warmup it prints, per case:
messages and payload bytes received per agent per second, CPU per agent (the workers'
process CPU; the router's apart), Zenoh sessions and links, threads and RSS per process,
the share of publishes made on time (under 95%: the machine could not hold the case in real
time; `cores used` and the 1-minute load average say whether other jobs took the CPU), and
the coverage (neighbours within r heard within 0.5 s). Each cell row carries its ratios
against the all-to-all row of the same size and topology, measured in the same run.

Topologies: ``peer`` (configs/zenoh/peer.json5: multicast scouting and autoconnect, on a
multicast port of its own so other runs on the machine are not joined), ``gossip`` (peers,
no multicast, gossip on and autoconnect off; every process connects to process 0, the entry
point), ``router`` (clients of one Zenoh router process, as `shiner-uav field --zenoh
router`), and ``gossip-auto`` (as gossip, autoconnect on; not in the default set).
Payload bytes are the message bytes (about 70 per state unsigned, +73 signed with --secure);
Zenoh framing is not counted.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import re
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, NoReturn, Sequence

from shiner_uav.bus.bench import machine

TOPOLOGIES = ("peer", "gossip", "router", "gossip-auto")
SCHEMES = ("all", "cells")
ROUTER_BOOT = ("import sys, zenoh; s = zenoh.open(zenoh.Config.from_file(sys.argv[1])); "
               "print('ready', flush=True); sys.stdin.read(); s.close()")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _write(path: Path, config: dict) -> Path:
    path.write_text(json.dumps(config, indent=2))
    return path


def topology_configs(topology: str, workers: int, tmp: Path) -> tuple[list[Path], Path | None]:
    """(one Zenoh config per worker, the router's config or None)."""
    if topology == "peer":
        from shiner_uav.config import config_dir

        text = (config_dir() / "zenoh" / "peer.json5").read_text()
        port = random.randint(20000, 60000)  # a multicast group of this run only
        text, count = re.subn(r"224\.0\.0\.224:7446", f"224.0.0.224:{port}", text)
        if count < 1:
            raise RuntimeError("configs/zenoh/peer.json5 no longer names 224.0.0.224:7446")
        path = tmp / "peer.json5"
        path.write_text(text)
        return [path] * workers, None
    if topology in ("gossip", "gossip-auto"):
        entry = free_port()
        autoconnect = {"peer": ["router", "peer"]} if topology == "gossip-auto" else {"peer": []}
        paths = []
        for w in range(workers):
            config = {"mode": "peer",
                      "listen": {"endpoints": [f"tcp/127.0.0.1:{entry}" if w == 0 else "tcp/127.0.0.1:0"]},
                      "connect": {"endpoints": [] if w == 0 else [f"tcp/127.0.0.1:{entry}"]},
                      "scouting": {"multicast": {"enabled": False},
                                   "gossip": {"enabled": True, "multihop": False, "autoconnect": autoconnect}}}
            paths.append(_write(tmp / f"{topology}-{w}.json5", config))
        return paths, None
    if topology == "router":
        port = free_port()
        router = _write(tmp / "router.json5", {"mode": "router", "listen": {"endpoints": [f"tcp/127.0.0.1:{port}"]},
                                               "scouting": {"multicast": {"enabled": False},
                                                            "gossip": {"enabled": False}}})
        client = _write(tmp / "client.json5", {"mode": "client", "connect": {"endpoints": [f"tcp/127.0.0.1:{port}"]},
                                               "scouting": {"multicast": {"enabled": False}}})
        return [client] * workers, router
    raise ValueError(f"unknown topology {topology!r} (known: {', '.join(TOPOLOGIES)})")


def _proc_cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _readline(proc: subprocess.Popen, what: str, log: Path) -> str:
    line = proc.stdout.readline()  # type: ignore[union-attr]
    if not line:
        proc.wait(timeout=10)
        tail = log.read_text().strip().splitlines()[-3:] if log.exists() else []
        raise RuntimeError(f"{what} exited ({proc.returncode}) before answering: {' | '.join(tail) or 'no output'}")
    return line.strip()


def run_case(n: int, topology: str, scheme: str, args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    """One size x topology x scheme: start the processes, fly, gather their figures."""
    workers = max(1, min(args.processes, n))
    configs, router_config = topology_configs(topology, workers, tmp)
    swarm = f"scale{random.randrange(16**8):08x}"
    procs: list[subprocess.Popen] = []
    router = None
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    try:
        if router_config is not None:
            log = tmp / "router.log"
            router = subprocess.Popen([sys.executable, "-c", ROUTER_BOOT, str(router_config)], stdin=subprocess.PIPE,
                                      stdout=subprocess.PIPE, stderr=log.open("w"), text=True, env=env)
            _readline(router, "the Zenoh router", log)
        ids = list(range(1, n + 1))
        logs = []
        for w in range(workers):
            spec = {"swarm": swarm, "ids": ids[w::workers], "n": n, "side_m": 10.0 * math.sqrt(n),
                    "speed_mps": args.speed, "seed": args.seed, "rate_hz": args.rate, "radius_m": args.radius,
                    "cell_m": args.cell_m if scheme == "cells" else 0.0, "margin_m": args.margin,
                    "zenoh_config": str(configs[w]), "sessions": args.session_mode, "secure": args.secure,
                    "warmup_s": args.warmup, "window_s": args.window}
            logs.append(tmp / f"worker-{w}.log")
            proc = subprocess.Popen([sys.executable, "-m", "shiner_uav.bus.scale_worker"], stdin=subprocess.PIPE,
                                    stdout=subprocess.PIPE, stderr=logs[-1].open("w"), text=True, env=env)
            proc.stdin.write(json.dumps(spec) + "\n")  # type: ignore[union-attr]
            proc.stdin.flush()  # type: ignore[union-attr]
            procs.append(proc)
        for w, proc in enumerate(procs):
            if _readline(proc, f"worker {w}", logs[w]) != "ready":
                raise RuntimeError(f"worker {w} did not say ready")
        t0 = time.time() + 1.0
        for proc in procs:
            proc.stdin.write(f"{t0}\n")  # type: ignore[union-attr]
            proc.stdin.flush()  # type: ignore[union-attr]
        router_cpu = 0.0
        if router is not None:
            time.sleep(max(0.0, t0 + args.warmup - time.time()))
            cpu0 = _proc_cpu_s(router.pid)
            time.sleep(max(0.0, t0 + args.warmup + args.window - time.time()))
            router_cpu = _proc_cpu_s(router.pid) - cpu0
        results = [json.loads(_readline(proc, f"worker {w}", logs[w])) for w, proc in enumerate(procs)]
    finally:
        for proc in procs:
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
        if router is not None:
            router.stdin.close()  # type: ignore[union-attr]
            try:
                router.wait(timeout=10)
            except subprocess.TimeoutExpired:
                router.kill()
    return summarise(n, topology, scheme, args, results, router_cpu, router is not None)


def summarise(n: int, topology: str, scheme: str, args: argparse.Namespace, results: list[dict],
              router_cpu_s: float, with_router: bool) -> dict[str, Any]:
    window = args.window
    total = {k: sum(r[k] for r in results) for k in ("cpu_s", "received", "received_bytes", "published",
                                                     "expected_published", "covered", "expected_pairs",
                                                     "sessions", "links")}
    return {
        "n": n, "topology": topology, "scheme": scheme, "sessions_mode": args.session_mode,
        "processes": len(results),
        "msgs_per_agent_s": total["received"] / n / window,
        "bytes_per_agent_s": total["received_bytes"] / n / window,
        "all_to_all_msgs_per_agent_s": (n - 1) * args.rate,
        "cpu_per_agent_pct": 100 * total["cpu_s"] / window / n,
        "router_cpu_pct": 100 * router_cpu_s / window if with_router else None,
        "cpu_per_agent_with_router_pct": 100 * (total["cpu_s"] + router_cpu_s) / window / n,
        "zenoh_sessions": total["sessions"] + (1 if with_router else 0),
        "links_per_session": total["links"] / max(1, total["sessions"]),
        "threads_per_process": max(r["threads"] for r in results),
        "rss_mb_per_process": sum(r["rss_mb"] for r in results) / len(results),
        "on_time_pct": 100 * total["published"] / max(1, total["expected_published"]),
        "late_mean_ms": max(r["late_mean_ms"] for r in results),
        "coverage_pct": 100 * total["covered"] / total["expected_pairs"] if total["expected_pairs"] else None,
        "cells_per_agent": sum(r["cells_per_agent"] * r["agents"] for r in results) / n,
        "zenoh_subscribers_per_process": max(r["zenoh_subscribers"] for r in results),
        "cores_used": (total["cpu_s"] + router_cpu_s) / window,
        "secure": args.secure,
        "verified_per_agent_s": sum(r["verified"] for r in results) / n / window,
        "signature_hits": sum(r["signature_hits"] for r in results),
        "load_avg_1min": os.getloadavg()[0],
    }


def _fmt(value: Any, digits: int = 1) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


HEADER = ("| N | topology | scheme | msg/agent/s | of (N-1)x5 | B/agent/s | vs all-to-all run | CPU/agent % | "
          "router % | cores used | load | sessions | links/session | threads/proc | RSS MB/proc | on time % | "
          "coverage % | cells/agent |")


def row(c: dict[str, Any], baseline: dict[str, Any] | None) -> str:
    ratio = "-"
    if baseline is not None and c is not baseline and baseline["msgs_per_agent_s"] > 0:
        ratio = (f"x{c['msgs_per_agent_s'] / baseline['msgs_per_agent_s']:.2f} msg, "
                 f"x{c['cpu_per_agent_pct'] / baseline['cpu_per_agent_pct']:.2f} CPU")
    cells = _fmt(c["cells_per_agent"]) if c["scheme"] == "cells" else "-"
    share = c["msgs_per_agent_s"] / c["all_to_all_msgs_per_agent_s"]
    return (f"| {c['n']} | {c['topology']}{'' if c['sessions_mode'] == 'shared' else ' (per-agent sessions)'} | "
            f"{c['scheme']} | {c['msgs_per_agent_s']:.0f} | {share:.2f} | {c['bytes_per_agent_s']:.0f} | {ratio} | "
            f"{c['cpu_per_agent_pct']:.2f} | {_fmt(c['router_cpu_pct'])} | {c['cores_used']:.2f} | "
            f"{c['load_avg_1min']:.1f} | {c['zenoh_sessions']} | "
            f"{c['links_per_session']:.1f} | {c['threads_per_process']} | {c['rss_mb_per_process']:.0f} | "
            f"{c['on_time_pct']:.1f} | {_fmt(c['coverage_pct'])} | {cells} |")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _csv(kind, known: Sequence[str] | None = None):
    def parse(text: str):
        items = [kind(x) for x in text.split(",") if x]
        if not items or (known is not None and any(i not in known for i in items)):
            raise argparse.ArgumentTypeError(f"{text!r}: a comma-separated list" +
                                             (f" of {', '.join(known)}" if known else ""))
        return items
    return parse


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m shiner_uav.bus.scale_bench", description=__doc__,
                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", type=_csv(int), default=[25, 50, 100, 250], help="vehicle counts (default 25,50,100,250)")
    p.add_argument("--topologies", type=_csv(str, TOPOLOGIES), default=["peer", "gossip", "router"],
                   help="peer,gossip,router (default) and gossip-auto")
    p.add_argument("--schemes", type=_csv(str, SCHEMES), default=list(SCHEMES), help="all,cells (default both)")
    p.add_argument("--sessions", type=_csv(str, ("shared", "per-agent")), default=["shared"],
                   help="shared (one Zenoh session per process, host mode; default) and/or per-agent")
    p.add_argument("--processes", type=int, default=4, help="worker processes per case (default 4)")
    p.add_argument("--window", type=float, default=10.0, help="measured seconds per case (default 10)")
    p.add_argument("--warmup", type=float, default=3.0, help="seconds flown before the window (default 3)")
    p.add_argument("--rate", type=float, default=5.0, help="state rate per agent, Hz (default 5)")
    p.add_argument("--radius", type=float, default=20.0, help="neighbour radius r, m (default 20)")
    p.add_argument("--cell-m", type=float, default=None, help="cell size, m (default r)")
    p.add_argument("--margin", type=float, default=None, help="subscription margin, m (default 2 x speed / rate + 1)")
    p.add_argument("--speed", type=float, default=1.0, help="agents' speed, m/s (default 1)")
    p.add_argument("--seed", type=int, default=1, help="positions and headings (default 1)")
    p.add_argument("--secure", choices=("off", "on", "shared"), default="off",
                   help="signed states: each agent verifies all it hears (on), or the agents of a process share "
                        "their verified signatures (shared); default off (unsigned)")
    p.add_argument("--json", default=None, metavar="PATH", help="also write every case as JSON to PATH")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    args.cell_m = args.radius if args.cell_m is None else args.cell_m
    args.margin = 2 * args.speed / args.rate + 1.0 if args.margin is None else args.margin
    try:
        from shiner_uav.bus.cells import CellGrid

        CellGrid(args.cell_m, args.radius, args.margin)
        if any(n < 2 or n > 255 for n in args.sizes) or args.processes < 1 or not args.window > 0 \
                or args.warmup < 0 or not args.rate > 0 or args.speed < 0:
            raise ValueError("--sizes 2..255, --processes >= 1, --window and --rate > 0, --warmup and --speed >= 0")
    except ValueError as exc:
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return 2
    print(f"machine: {machine()}; window {args.window:g} s after {args.warmup:g} s, {args.processes} processes, "
          f"r = {args.radius:g} m, cell {args.cell_m:g} m, margin {args.margin:g} m, speed {args.speed:g} m/s, "
          f"signatures {args.secure}", flush=True)
    print(HEADER)
    print("|" + "---|" * (HEADER.count("|") - 1))
    cases: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="scale-bench-") as tmp:
        for topology in args.topologies:
            for n in args.sizes:
                for args.session_mode in args.sessions:
                    baseline = None
                    for scheme in args.schemes:
                        try:
                            case = run_case(n, topology, scheme, args, Path(tmp))
                        except RuntimeError as exc:
                            print(f"| {n} | {topology} | {scheme} | failed: {exc} |", flush=True)
                            continue
                        baseline = case if scheme == "all" else baseline
                        cases.append(case)
                        print(row(case, baseline), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps({"machine": machine(), "args": {k: v for k, v in vars(args).items()},
                                               "cases": cases}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
