"""Fuzz a running swarm over Zenoh: `python -m shiner_uav.bus.fuzz --swarm NAME [--count 100000]`.

Waits until it hears the target agent's states, then puts `--count` malformed payloads
(shiner_uav.bus.hostile: random bytes, mutated genuine messages, extreme field values, wrong
lengths, forged signatures, bad keys) on the swarm's state, status, command and ack keys, at
`--rate` per second, aimed at the target's sysid and at phantom ones. Then it checks that the
target is still alive and flying: its own states (verified against the roster with
`--keyring`) kept arriving, with an advancing seq and a changing position, during and after
the fuzzing. Prints the counts; exit status 0 if the target survived, 1 if not, 2 on bad
arguments. Listen-only apart from the hostile payloads: it never publishes a valid state.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import random
import sys
import time
from collections import Counter
from typing import NoReturn, Sequence

from shiner_uav.bus.base import BusError
from shiner_uav.bus.hostile import malformed
from shiner_uav.bus.keyexpr import validate_swarm
from shiner_uav.bus.watch import StateWatch


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def build_parser(prog: str = "python -m shiner_uav.bus.fuzz", doc: str | None = __doc__) -> argparse.ArgumentParser:
    p = _Parser(prog=prog, description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--swarm", required=True, help="swarm name")
    p.add_argument("--zenoh-config", default=None, help="Zenoh JSON5 file or profile name (default: peer)")
    p.add_argument("--keyring", default=None, metavar="DIR",
                   help="a keyring (any bundle) whose roster verifies the target's states (secure swarms)")
    return p


def _roster(path: str | None):
    if path is None:
        return None
    from shiner_uav.keys.keyring import Keyring

    return Keyring.open(path).roster()


async def fuzz(args: argparse.Namespace) -> dict:
    from shiner_uav.bus.zenoh_bus import ZenohBus

    bus = ZenohBus(args.swarm, None, args.zenoh_config)
    watch = StateWatch(bus, args.swarm, _roster(args.keyring))
    counts: Counter[str] = Counter()
    try:
        deadline = time.monotonic() + args.wait
        while time.monotonic() < deadline:
            heard = watch.heard()
            if (args.target in heard) if args.target else heard:
                break
            await asyncio.sleep(0.1)
        heard = watch.heard()
        target = args.target or (heard[0] if heard else None)
        if target is None or target not in heard:
            return {"ok": False, "reason": f"no state from {'sysid %d' % args.target if args.target else 'any agent'} "
                                           f"within {args.wait:g} s", "sent": {}, "target": target}
        t_start = time.monotonic()
        rng = random.Random(args.seed)
        genuine = [(k, p) for _, k, p in list(watch.raw)]
        aims = [target, *rng.sample(range(1, 256), 8)]
        stream = malformed(rng, args.swarm, aims, time.time(), genuine)
        batch = max(1, int(args.rate / 100))
        next_t = time.monotonic()
        sent = 0
        while sent < args.count:
            for _ in range(min(batch, args.count - sent)):
                category, key, payload = next(stream)
                try:
                    bus.put(key, payload)
                    counts[category] += 1
                except BusError:
                    counts["put_failed"] += 1
                sent += 1
            next_t += batch / args.rate
            await asyncio.sleep(max(0.0, next_t - time.monotonic()))
        t_fuzzed = time.monotonic()
        await asyncio.sleep(args.settle)
        during_ok, during = watch.alive_and_moving(target, t_start)
        after_ok, after = watch.alive_and_moving(target, t_fuzzed)
        return {
            "ok": during_ok and after_ok, "target": target, "sent": dict(counts), "total": sum(counts.values()),
            "fuzz_s": round(t_fuzzed - t_start, 2), "during": during, "after": after,
            "zenoh": {k: v for k, v in bus.counters.items() if v},
            "reason": "" if during_ok and after_ok else (during if not during_ok else after),
        }
    finally:
        bus.close()


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    parser.add_argument("--count", type=int, default=100_000, help="malformed payloads to send (default 100000)")
    parser.add_argument("--rate", type=float, default=5000.0, help="payloads per second (default 5000)")
    parser.add_argument("--target", type=int, default=None, help="the agent's sysid (default: the first heard)")
    parser.add_argument("--wait", type=float, default=30.0, help="seconds to wait for the target (default 30)")
    parser.add_argument("--settle", type=float, default=3.0, help="seconds to watch after fuzzing (default 3)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--json", action="store_true", help="one JSON object on stdout")
    args = parser.parse_args(argv)
    try:
        validate_swarm(args.swarm)
        if args.count < 1 or not args.rate > 0 or args.wait < 0 or args.settle < 0:
            raise ValueError("--count >= 1, --rate > 0, --wait and --settle >= 0")
        if args.target is not None and not 1 <= args.target <= 255:
            raise ValueError("--target must be a sysid 1..255")
        result = asyncio.run(fuzz(args))
    except (BusError, ValueError) as exc:
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # noqa: BLE001 - a keyring error and the like: one line
        if type(exc).__name__ != "KeyringError":
            raise
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(result))
    else:
        print(f"sent {result.get('total', 0)} malformed payloads in {result.get('fuzz_s', 0)} s: "
              + ", ".join(f"{k} {v}" for k, v in sorted(result.get("sent", {}).items())))
        print(f"during: {result.get('during', '-')}")
        print(f"after:  {result.get('after', '-')}")
        print("target alive and flying" if result["ok"] else f"FAILED: {result['reason']}")
    return 0 if result["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
