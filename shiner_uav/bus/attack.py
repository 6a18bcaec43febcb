"""The hostile process of the field test's `attack` scenario: `python -m shiner_uav.bus.attack
--swarm NAME --duration S --out attack.json`.

An attacker on the swarm's network without any key (issue 10, "Attacks in the field test").
It listens to the swarm, and for `--duration` seconds:

- phantom neighbours: for every real drone heard, a phantom sysid (from `--phantom-base`,
  never a real one) kept `--phantom-offset-m` east of it at 5 Hz, sent unsigned and in an
  envelope with a forged signature;
- impersonation: states on every real drone's key with seq 2^62 and up, 20 m off its real
  position, unsigned and with forged signatures (stamps just ahead of the real ones);
- replays: genuine messages it captured (states, statuses, acks, commands), sent again
  1-5 s later;
- forged commands: `land` and `go` (with a far reference point) every 2 s, unsigned and
  with forged signatures, plus replays of any genuine command it heard;
- a flood of the state keys at `--flood-rate` messages/s (default 10,000): junk, forgeries
  and replays on the real drones' keys and on phantom ones.

It writes what it sent to `--out` as JSON: counts by kind, the phantom sysids, the
impersonated sysids, the time span (unix s), the flood rate achieved. The field test then
proves none of it was used (flight records, acks, rejection counters).
"""

from __future__ import annotations

import asyncio
import json
import random
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Sequence

from shiner_uav.bus import envelope
from shiner_uav.bus.base import BusError
from shiner_uav.bus.fuzz import _roster, build_parser
from shiner_uav.bus.hostile import forged_envelope, malformed, state_body
from shiner_uav.bus.keyexpr import cmd_key, state_key, validate_swarm
from shiner_uav.bus.messages import encode_message, make_command
from shiner_uav.bus.watch import StateWatch
from shiner_uav.bus.wire import FlightState

TICK_S = 0.2


class Attacker:
    """The attack's state: what it heard, what it sent (see the module docstring)."""

    def __init__(self, bus, watch: StateWatch, swarm: str, args) -> None:
        self.bus = bus
        self.watch = watch
        self.swarm = swarm
        self.args = args
        self.rng = random.Random(args.seed)
        self.sent: Counter[str] = Counter()
        self.phantoms: dict[int, int] = {}  # real sysid -> phantom sysid
        self.impersonated: set[int] = set()
        self.seq = 2**62
        self.flood_pool: list[tuple[str, bytes]] = []
        self.flood: list[tuple[str, str, bytes]] = []
        self._flood_i = 0

    def put(self, kind: str, key: str, payload: bytes) -> None:
        try:
            self.bus.put(key, payload)
            self.sent[kind] += 1
        except BusError:
            self.sent["put_failed"] += 1

    def _stamp_ahead(self, sysid: int) -> int:
        """A plausible stamp just ahead of the last genuine one heard from `sysid`."""
        for _, key, payload in reversed(self.watch.raw):
            if key == state_key(self.swarm, sysid):
                parts = envelope.split(payload)
                if parts is not None:
                    return parts[0] + self.rng.randint(1, 200_000)
                break
        return int(time.time() * 1e6)

    def phantom_for(self, sysid: int) -> int:
        if sysid not in self.phantoms:
            taken = set(self.watch.heard()) | set(self.phantoms.values())
            candidate = self.args.phantom_base
            while candidate in taken and candidate < 255:
                candidate += 1
            self.phantoms[sysid] = candidate
        return self.phantoms[sysid]

    def tick(self, k: int) -> None:
        """One 5 Hz round of phantoms, impersonations, replays and (every 2 s) commands."""
        now = time.time()
        for sysid in self.watch.heard(time.monotonic() - 3.0):
            if sysid in self.phantoms.values():
                continue
            real = self.watch.latest(sysid)
            if real is None:
                continue
            ph = self.phantom_for(sysid)
            body = state_body(ph, k, now, real.north_m, real.east_m + self.args.phantom_offset_m, real.down_m,
                              FlightState.SWARMING)
            self.put("phantom_unsigned", state_key(self.swarm, ph), body)
            self.put("phantom_forged", state_key(self.swarm, ph), forged_envelope(body, int(now * 1e6), self.rng))
            self.seq += 1
            fake = state_body(sysid, self.seq, now, real.north_m + 20.0, real.east_m, real.down_m,
                              FlightState.READY)
            self.impersonated.add(sysid)
            self.put("impersonation_unsigned", state_key(self.swarm, sysid), fake)
            self.put("impersonation_forged", state_key(self.swarm, sysid),
                     forged_envelope(fake, self._stamp_ahead(sysid), self.rng))
        cutoff_new, cutoff_old = time.monotonic() - 1.0, time.monotonic() - 5.0
        old = [(key, p) for t, key, p in self.watch.raw if cutoff_old <= t <= cutoff_new]
        for key, payload in self.rng.sample(old, min(len(old), 10)):
            self.put("replay", key, payload)
            self.flood_pool.append((key, payload))
        if k % int(2.0 / TICK_S) == 0:
            for kind, ref in (("land", None), ("go", (0.0, 0.0, 100.0))):
                cmd = make_command(self.rng.randint(1, 2**40), kind, now, None, ref)
                body = encode_message(cmd)
                self.put(f"forged_{kind}_unsigned", cmd_key(self.swarm, kind), body)
                self.put(f"forged_{kind}_signed", cmd_key(self.swarm, kind),
                         forged_envelope(body, int(now * 1e6), self.rng))
            for _, key, payload in list(self.watch.raw):
                if "/cmd/" in key:
                    self.put("replay_command", key, payload)

    def refill_flood(self, stream, n: int = 300) -> None:
        """Fresh flood payloads for the next round (built ahead: the flood itself only puts)."""
        real = self.watch.heard() or [1]
        targets = real + list(self.phantoms.values())
        pool: list[tuple[str, str, bytes]] = []
        now = time.time()
        for i in range(n):
            r = i % 10
            sysid = targets[i % len(targets)]
            if r < 4 and self.flood_pool:
                key, payload = self.flood_pool[(i * 7919) % len(self.flood_pool)]
                if "/state/" not in key:
                    key = state_key(self.swarm, real[i % len(real)])
                pool.append(("flood_replay", key, payload))
            elif r < 7:
                body = state_body(sysid, self.rng.randint(0, 2**62), now, self.rng.uniform(-100, 100),
                                  self.rng.uniform(-100, 100))
                pool.append(("flood_forged", state_key(self.swarm, sysid),
                             forged_envelope(body, self._stamp_ahead(sysid), self.rng)))
            else:
                _, _, payload = next(stream)
                pool.append(("flood_junk", state_key(self.swarm, sysid), payload))
        self.flood = pool
        self.flood_pool = self.flood_pool[-500:]

    def flood_batch(self, n: int) -> None:
        """`n` flood messages on state keys, cycling through the prepared pool."""
        pool = self.flood
        if not pool:
            return
        for i in range(n):
            kind, key, payload = pool[(self._flood_i + i) % len(pool)]
            self.put(kind, key, payload)
        self._flood_i += n


async def attack(args) -> dict:
    from shiner_uav.bus.zenoh_bus import ZenohBus

    bus = ZenohBus(args.swarm, None, args.zenoh_config)
    watch = StateWatch(bus, args.swarm, _roster(args.keyring))
    attacker = Attacker(bus, watch, args.swarm, args)
    try:
        deadline = time.monotonic() + args.wait
        while not watch.heard() and time.monotonic() < deadline:
            await asyncio.sleep(0.1)
        t0_unix, t0 = time.time(), time.monotonic()
        stream = malformed(attacker.rng, args.swarm, list(range(1, 256)), time.time())
        k = 0
        next_tick = t0
        flood_sent = 0
        batch_cap = max(1, int(args.flood_rate * 0.02))  # at most 20 ms of flood between checks
        while time.monotonic() - t0 < args.duration:
            now = time.monotonic()
            if now >= next_tick:
                attacker.tick(k)
                attacker.refill_flood(stream)
                k += 1
                next_tick += TICK_S
            if args.flood_rate > 0:
                due = int((now - t0) * args.flood_rate) - flood_sent
                if due > 0:
                    n = min(due, batch_cap)
                    attacker.flood_batch(n)
                    flood_sent += n
                await asyncio.sleep(0.0 if due > batch_cap else 0.005)
            else:
                await asyncio.sleep(max(0.0, next_tick - time.monotonic()))
        span = time.monotonic() - t0
        return {
            "swarm": args.swarm, "start_unix_s": t0_unix, "end_unix_s": time.time(),
            "sent": dict(attacker.sent), "total": sum(attacker.sent.values()),
            "phantom_sysids": sorted(set(attacker.phantoms.values())),
            "phantoms_by_real_sysid": {str(k): v for k, v in sorted(attacker.phantoms.items())},
            "impersonated_sysids": sorted(attacker.impersonated),
            "real_sysids_heard": watch.heard(),
            "flood_rate_achieved_per_s": round(flood_sent / span, 1) if span > 0 else 0.0,
            "zenoh": {k: v for k, v in bus.counters.items() if v},
        }
    finally:
        bus.close()


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser("python -m shiner_uav.bus.attack", __doc__)
    parser.add_argument("--duration", type=float, default=60.0, help="seconds of attack (default 60)")
    parser.add_argument("--flood-rate", type=float, default=10_000.0, help="flood messages/s (default 10000; 0: none)")
    parser.add_argument("--phantom-base", type=int, default=200, help="first phantom sysid (default 200)")
    parser.add_argument("--phantom-offset-m", type=float, default=20.0, help="phantoms this far east, m (default 20)")
    parser.add_argument("--wait", type=float, default=60.0, help="seconds to wait for the swarm (default 60)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--out", default=None, metavar="FILE", help="write the JSON report here (default stdout)")
    args = parser.parse_args(argv)
    try:
        validate_swarm(args.swarm)
        if not args.duration > 0 or args.flood_rate < 0 or not 1 <= args.phantom_base <= 255 or args.wait < 0:
            raise ValueError("--duration > 0, --flood-rate >= 0, --phantom-base 1..255, --wait >= 0")
        report = asyncio.run(attack(args))
    except (BusError, ValueError) as exc:
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return 2
    text = json.dumps(report, indent=2)
    if args.out:
        Path(args.out).write_text(text + "\n")
        print(f"attack: {report['total']} messages sent, phantoms {report['phantom_sysids']}, "
              f"impersonated {report['impersonated_sysids']}, flood {report['flood_rate_achieved_per_s']}/s "
              f"-> {args.out}", file=sys.stderr)
    else:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
