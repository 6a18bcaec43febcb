"""CPU cost of signing and verification: `python -m shiner_uav.bus.bench [--neighbours 10 100]`.

Replays, in one process and on a simulated clock, what a drone's bus does each second with
N neighbours publishing states at `--rate` Hz: verify every neighbour's signed state, then
offer it to the neighbour table (secure path); or offer the bare state (unsigned path, the
baseline, timed in the same process); plus signing its own states (at the same rate) and
its 1 Hz status. Prints microseconds per operation, the share of one core, and the ratio of
the secure to the unsigned receive path; and the share with the Verifier's `min_interval_s`
= 0.4 s (each neighbour verified at most 2.5 times a second). The Zenoh transport's own cost is the same on both
paths and is not included (the agent benchmark measures the whole agent).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from typing import Sequence

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
from cryptography.hazmat.primitives import serialization

from shiner_uav.bus.keyexpr import state_key, status_key
from shiner_uav.bus.messages import encode_message, make_status
from shiner_uav.bus.neighbours import NeighbourTable
from shiner_uav.bus.security import Signer, Verifier
from shiner_uav.bus.wire import WIRE_VERSION, FlightState, StateMessage, encode_state
from shiner_uav.keys.roster import Roster

SWARM = "bench"
DECIMATE_S = 0.4  # the min_interval_s of the decimated variant
UNIX0 = 1_800_000_000.0


def machine() -> str:
    model = platform.processor() or platform.machine()
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} CPU(s), Python {platform.python_version()}"


def _streams(n: int, rate_hz: float, duration_s: float):
    """Signed and unsigned payloads of n neighbours (sysids 2..n+1) over duration_s."""
    keys = {s: Ed25519PrivateKey.generate() for s in range(2, n + 2)}
    roster = Roster(SWARM)
    for s, k in keys.items():
        roster = roster.with_drone(s, k.public_key().public_bytes(serialization.Encoding.Raw,
                                                                   serialization.PublicFormat.Raw))
    t = [0.0]
    signers = {s: Signer(s, k, unix_us=lambda: int((UNIX0 + t[0]) * 1e6)) for s, k in keys.items()}
    signed, bare = [], []
    steps = int(duration_s * rate_hz)
    for i in range(steps):
        t[0] = i / rate_hz
        for s in keys:
            body = encode_state(StateMessage(WIRE_VERSION, s, i, UNIX0 + t[0], float(s), -float(s), -20.0,
                                             0.5, 0.1, 0.0, 3.2, FlightState.SWARMING))
            key = state_key(SWARM, s)
            signed.append((t[0] + 0.01, key, signers[s].sign(key, body)))
            bare.append((t[0] + 0.01, key, body))
    return roster, signed, bare


def _time_receive(items, roster: Roster | None, min_interval_s: float = 0.0) -> tuple[float, int]:
    """CPU seconds to take every item through (verify +) table.offer; accepted count."""
    table = NeighbourTable(1, staleness_s=2.0)
    verifier = Verifier(SWARM, roster, min_interval_s=min_interval_s) if roster is not None else None
    accepted = 0
    t0 = time.process_time()
    if verifier is None:
        for now, key, payload in items:
            accepted += table.offer(key, payload, now, UNIX0 + now)
    else:
        for now, key, payload in items:
            try:
                body = verifier.verify(key, payload, now, UNIX0 + now)
            except Exception:  # noqa: BLE001 - counted by the verifier; the bench only times
                continue
            accepted += table.offer(key, body, now, UNIX0 + now)
    return time.process_time() - t0, accepted


def _time_signing(count: int) -> tuple[float, float]:
    """CPU microseconds per own state and per own status signed (encode + sign)."""
    signer = Signer(1, Ed25519PrivateKey.generate())
    t0 = time.process_time()
    for i in range(count):
        body = encode_state(StateMessage(WIRE_VERSION, 1, i, UNIX0, 1.0, 2.0, -20.0, 0.5, 0.1, 0.0, 3.2,
                                         FlightState.SWARMING))
        signer.sign(state_key(SWARM, 1), body)
    state_us = (time.process_time() - t0) / count * 1e6
    t0 = time.process_time()
    for i in range(count):
        body = encode_message(make_status(1, i, UNIX0, "swarming", FlightState.SWARMING, battery_pct=80,
                                          lat_deg=47.0, lon_deg=8.0, neighbours=9))
        signer.sign(status_key(SWARM, 1), body)
    return state_us, (time.process_time() - t0) / count * 1e6


def run_bench(neighbours: Sequence[int] = (10, 100), rate_hz: float = 5.0, duration_s: float = 20.0,
              repeats: int = 3) -> dict:
    """The figures, as a dict (see the module docstring)."""
    out: dict = {"machine": machine(), "rate_hz": rate_hz, "simulated_s": duration_s, "repeats": repeats,
                 "cases": []}
    sign_state_us, sign_status_us = min(_time_signing(1000) for _ in range(repeats))
    out["sign_state_us"], out["sign_status_us"] = round(sign_state_us, 1), round(sign_status_us, 1)
    for n in neighbours:
        roster, signed, bare = _streams(n, rate_hz, duration_s)
        # best of `repeats`: on a shared machine the least disturbed run is the cost
        bare_s, bare_ok = min(_time_receive(bare, None) for _ in range(repeats))
        secure_s, secure_ok = min(_time_receive(signed, roster) for _ in range(repeats))
        if bare_ok != len(bare) or secure_ok != len(signed):
            raise RuntimeError(f"bench messages refused: {bare_ok}/{len(bare)} bare, {secure_ok}/{len(signed)} signed")
        decimated_s, decimated_ok = min(_time_receive(signed, roster, DECIMATE_S) for _ in range(repeats))
        per_bare_us = bare_s / len(bare) * 1e6
        per_secure_us = secure_s / len(signed) * 1e6
        msgs_per_s = n * rate_hz
        own_sign_s = rate_hz * sign_state_us * 1e-6 + sign_status_us * 1e-6  # per second
        out["cases"].append({
            "neighbours": n,
            "messages_per_s": msgs_per_s,
            "unsigned_receive_us": round(per_bare_us, 1),
            "secure_receive_us": round(per_secure_us, 1),
            "ratio_secure_to_unsigned": round(per_secure_us / per_bare_us, 1),
            "unsigned_core_share_pct": round(msgs_per_s * per_bare_us * 1e-4, 3),
            "secure_core_share_pct": round(msgs_per_s * per_secure_us * 1e-4 + own_sign_s * 100, 3),
            "security_added_core_share_pct": round(
                msgs_per_s * (per_secure_us - per_bare_us) * 1e-4 + own_sign_s * 100, 3),
            "decimated_core_share_pct": round(decimated_s / duration_s * 100 + own_sign_s * 100, 3),
            "decimated_used_per_neighbour_hz": round(decimated_ok / n / duration_s, 2),
        })
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m shiner_uav.bus.bench", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--neighbours", type=int, nargs="+", default=[10, 100], help="neighbour counts (default 10 100)")
    parser.add_argument("--rate", type=float, default=5.0, help="each neighbour's state rate, Hz (default 5)")
    parser.add_argument("--duration", type=float, default=20.0, help="simulated seconds per case (default 20)")
    parser.add_argument("--repeats", type=int, default=3, help="runs per figure, the best is kept (default 3)")
    parser.add_argument("--json", action="store_true", help="one JSON object on stdout")
    args = parser.parse_args(argv)
    if any(n < 1 or n > 250 for n in args.neighbours) or not args.rate > 0 or not args.duration > 0:
        print(f"{parser.prog}: error: --neighbours 1..250, --rate and --duration > 0", file=sys.stderr)
        return 2
    figures = run_bench(args.neighbours, args.rate, args.duration, max(1, args.repeats))
    if args.json:
        print(json.dumps(figures))
        return 0
    print(f"machine: {figures['machine']} (best of {figures['repeats']} runs, process CPU time)")
    print(f"own signing: state {figures['sign_state_us']} us, status {figures['sign_status_us']} us "
          f"(encode + Ed25519 sign)")
    for c in figures["cases"]:
        print(f"{c['neighbours']:4d} neighbours at {args.rate:g} Hz ({c['messages_per_s']:g} msg/s): receive "
              f"{c['secure_receive_us']} us signed vs {c['unsigned_receive_us']} us unsigned "
              f"(x{c['ratio_secure_to_unsigned']}); one core: {c['secure_core_share_pct']}% secure "
              f"(own signing included) vs {c['unsigned_core_share_pct']}% unsigned, "
              f"+{c['security_added_core_share_pct']}% for security; with min_interval_s {DECIMATE_S}: "
              f"{c['decimated_core_share_pct']}% ({c['decimated_used_per_neighbour_hz']} Hz used per neighbour)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
