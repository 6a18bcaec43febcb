"""Bus monitor: `python -m shiner_uav.bus --swarm NAME` prints what this computer hears.

Listen-only (never publishes, so it cannot become anyone's neighbour): opens a Zenoh
session with the given profile, validates every payload with a NeighbourTable (after
verifying its signature against the roster of `--keyring`, for a secure swarm), and every
--interval seconds prints the fresh neighbours and the rejection counters. It hears every
state of both key schemes (``state/*`` and every cell, ``cell/*/*/state/*``). Use it on a
ground station or a companion computer to check that the swarm network works.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time
from typing import NoReturn, Sequence

from shiner_uav.bus.base import BusError
from shiner_uav.bus.keyexpr import all_state_wildcards
from shiner_uav.bus.neighbours import NeighbourTable
from shiner_uav.bus.wire import validate_swarm
from shiner_uav.keys.keyring import KeyringError


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="python -m shiner_uav.bus", description=__doc__,
                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--swarm", required=True, help="swarm name (the <swarm> in shiner/<swarm>/state/<sysid>)")
    parser.add_argument("--zenoh-config", default=None,
                        help="Zenoh JSON5 file or profile name under configs/zenoh/ (default: peer)")
    parser.add_argument("--duration", type=float, default=10.0, help="seconds to listen (default 10; 0 = forever)")
    parser.add_argument("--interval", type=float, default=1.0, help="seconds between reports (default 1)")
    parser.add_argument("--staleness", type=float, default=2.0, help="neighbour staleness limit, s (default 2)")
    parser.add_argument("--keyring", default=None, metavar="DIR",
                        help="verify signatures against this keyring's roster (a secure swarm)")
    parser.add_argument("--json", action="store_true", help="one JSON object per report on stdout")
    return parser


def _report(table: NeighbourTable, as_json: bool, security: dict[str, int] | None = None) -> str:
    now_s = time.monotonic()
    fresh = table.fresh(now_s)
    if as_json:
        return json.dumps({
            "t": time.time(),
            "neighbours": [
                {"sysid": n.sysid, "flight_state": n.flight_state.name, "seq": n.seq, "north_m": n.north_m,
                 "east_m": n.east_m, "down_m": n.down_m, "vn_mps": n.vn_mps, "ve_mps": n.ve_mps,
                 "vd_mps": n.vd_mps, "sensor": n.sensor, "age_s": round(n.age_s, 3),
                 "latency_s": round(time.time() - n.sent_time_s - n.age_s, 4)}
                for n in fresh
            ],
            "counters": table.counters,
            "security": security,
        })
    counts = " ".join(f"{k}={v}" for k, v in {**table.counters, **(security or {})}.items() if v) or "none"
    lines = [f"{len(fresh)} fresh neighbour(s); counters: {counts}"]
    for n in fresh:
        sensor = "-" if n.sensor is None else f"{n.sensor:.3f}"
        lines.append(f"  sysid {n.sysid:3d} {n.flight_state.name:9s} seq {n.seq:7d}  N {n.north_m:8.2f} "
                     f"E {n.east_m:8.2f} D {n.down_m:7.2f} m  v ({n.vn_mps:5.2f},{n.ve_mps:5.2f},"
                     f"{n.vd_mps:5.2f}) m/s  sensor {sensor}  age {n.age_s:5.2f} s")
    return "\n".join(lines)


async def monitor(args: argparse.Namespace) -> int:
    from shiner_uav.bus.zenoh_bus import ZenohBus

    table = NeighbourTable(own_sysid=0, staleness_s=args.staleness)  # 0: no vehicle, hear everyone
    bus = ZenohBus(args.swarm, None, args.zenoh_config)  # no sysid: no publisher at all
    offer = lambda key, payload: table.offer(key, payload, time.monotonic(), time.time())  # noqa: E731
    verifier = None
    if args.keyring:
        from shiner_uav.bus.security import Rejected, Verifier
        from shiner_uav.keys.keyring import Keyring

        verifier = Verifier(args.swarm, Keyring.open(args.keyring).roster())

        def verified(key: str, payload: bytes) -> None:
            try:
                offer(key, verifier.verify(key, payload, time.monotonic(), time.time()))
            except Rejected:
                pass

        bus.subscribe(verified)
    else:
        bus.subscribe(offer)
    wildcards = " and ".join(all_state_wildcards(args.swarm))
    print(f"listening on {wildcards} with {bus.config_path}", file=sys.stderr, flush=True)
    try:
        end_s = time.monotonic() + args.duration if args.duration > 0 else float("inf")
        while True:
            await asyncio.sleep(min(args.interval, max(0.0, end_s - time.monotonic())))
            print(_report(table, args.json, verifier.counters if verifier else None), flush=True)
            if time.monotonic() >= end_s:
                return 0
    finally:
        bus.close()


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        validate_swarm(args.swarm)
        if not args.interval > 0 or not args.staleness > 0 or args.duration < 0:
            raise ValueError("--interval and --staleness must be > 0, --duration >= 0")
        return asyncio.run(monitor(args))
    except (BusError, ValueError, KeyringError) as exc:
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
