"""Benchmark one live agent: `python -m shiner_uav.agent.bench [--duration S] [--neighbours 10 100] [--secure on off]`.

Runs a real `mock-vehicle` process (telemetry at 10 Hz), a real `shiner-uav agent` process,
and, in this process, N Zenoh neighbours publishing at 5 Hz around the agent. Prints the
agent's CPU share of one core while swarming, its peak RSS, step compute time p50/p99,
setpoint period jitter p99 (from the agent's own tlog send times) and the age of neighbour
states when a step used them (p50/p99). Targets: < 3 % of a core, < 100 MB, step p99 < 2 ms,
jitter p99 < 20 ms.

Security: with `--secure on` the agent runs with its keyring bundle (every state, status and
ack it sends is signed, every neighbour state verified against the roster) and each neighbour
signs its states with its own key; `off` is the unsigned baseline (--insecure). A swarming
agent verifies the newest state of each neighbour when a step uses it (lazy states, see
shiner_uav.bus.secure_bus): with dt 0.2 s and neighbours at 5 Hz that is every state, with
the shipped dt 1.0 s (`--dt 1.0`) one in five, the others superseded unverified. Each
(neighbours, security) pair is one run; the CPU share of a signed run is also printed as a
ratio to the unsigned run with as many neighbours, measured by this same process.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import psutil

from shiner_uav.config import config_dir

ORIGIN = (47.397742, 8.545594, 488.0)
TARGETS = {"cpu_pct": 3.0, "rss_mb": 100.0, "step_p99_ms": 2.0, "jitter_p99_ms": 20.0}


def _exe(name: str) -> list[str]:
    found = shutil.which(name) or str(Path(sys.executable).with_name(name))
    return [found]


def _bench_config(dt_s: float, path: Path) -> None:
    text = (config_dir() / "agent.toml").read_text()
    text = text.replace("dt_s = 1.0", f"dt_s = {dt_s}")
    text += f"\n[reference]\nlat_deg = {ORIGIN[0]}\nlon_deg = {ORIGIN[1]}\nalt_m = {ORIGIN[2]}\n"
    path.write_text(text)


class Neighbours(threading.Thread):
    """n Zenoh publishers (sysids 2..n+1) at rate_hz, placed around the origin, drifting slowly;
    each signs its states with its own key when `keyring` is given."""

    def __init__(self, swarm: str, n: int, rate_hz: float, zenoh_config: Path | None, keyring=None) -> None:
        super().__init__(daemon=True)
        import zenoh

        from shiner_uav.bus.zenoh_bus import load_zenoh_config

        cfg, _ = load_zenoh_config(zenoh_config)
        self.session = zenoh.open(cfg)
        self.pubs = [(i, self.session.declare_publisher(f"shiner/{swarm}/state/{i}")) for i in range(2, n + 2)]
        self.period_s = 1.0 / rate_hz
        self.stop = threading.Event()
        rng = np.random.default_rng(0)
        self.pos = rng.uniform(-15.0, 15.0, size=(n, 2))
        self.signers = {}
        if keyring is not None:
            from shiner_uav.bus.security import Signer

            self.signers = {i: Signer(i, keyring.secret_key(i)) for i in range(2, n + 2)}
        self.keys = {i: f"shiner/{swarm}/state/{i}" for i in range(2, n + 2)}

    def run(self) -> None:
        from shiner_uav.bus.wire import WIRE_VERSION, FlightState, StateMessage, encode_state, frame_id_of

        frame = frame_id_of(*ORIGIN)
        seq = 0
        next_t = time.monotonic()
        while not self.stop.is_set():
            seq += 1
            for k, (sysid, pub) in enumerate(self.pubs):
                n, e = self.pos[k] + 0.5 * np.sin(seq * 0.05 + k)
                msg = StateMessage(WIRE_VERSION, sysid, seq, time.time(), float(n), float(e), -20.0,
                                   0.1, 0.0, 0.0, 5.0, FlightState.SWARMING, frame)
                body = encode_state(msg)
                signer = self.signers.get(sysid)
                pub.put(signer.sign(self.keys[sysid], body) if signer is not None else body)
            next_t += self.period_s
            self.stop.wait(max(0.0, next_t - time.monotonic()))

    def close(self) -> None:
        self.stop.set()
        self.join(timeout=2)
        for _, pub in self.pubs:
            pub.undeclare()
        self.session.close()


def _tlog_send_times(path: Path, t0: float, t1: float) -> np.ndarray:
    from pymavlink import mavutil

    mlog = mavutil.mavlink_connection(str(path), robust_parsing=True)
    times = []
    while True:
        msg = mlog.recv_match(type="SET_POSITION_TARGET_LOCAL_NED")
        if msg is None:
            break
        if t0 <= msg._timestamp <= t1:
            times.append(msg._timestamp)
    return np.array(times)


def run_bench(duration_s: float = 30.0, dt_s: float = 0.5, port: int = 17900, neighbours: int = 10,
              neighbour_rate_hz: float = 5.0, zenoh_config: Path | None = None, secure: bool = False) -> dict[str, float]:
    """Run the benchmark and return its figures (`secure`: a signed bus, see the module docstring)."""
    work = Path(tempfile.mkdtemp(prefix="shiner-agent-bench-"))
    cfg_path = work / "agent.toml"
    _bench_config(dt_s, cfg_path)
    swarm = f"bench{os.getpid()}n{neighbours}{'s' if secure else 'u'}"
    ring = None
    if secure:
        from shiner_uav.keys.keyring import Keyring

        ring = Keyring.create(work / "keys", swarm, list(range(1, neighbours + 2)))
        bundle = ring.export_bundle(1, work / "drone-1")
    mock = subprocess.Popen(
        [*_exe("mock-vehicle"), "--sysid", "1", "--count", "1", "--mavlink", f"udpin:127.0.0.1:{port}",
         "--origin", ",".join(map(str, ORIGIN)), "--field", "cone", "--param", "MOCK_BOOT_SCALE=0.05"],  # a 2 s boot
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    agent = None
    pubs = None
    try:
        line = mock.stdout.readline() if mock.stdout else ""
        if "ready" not in line:
            raise RuntimeError(f"mock-vehicle did not start: {line!r}")
        pubs = Neighbours(swarm, neighbours, neighbour_rate_hz, zenoh_config, keyring=ring)
        pubs.start()
        cmd = [*_exe("shiner-uav"), "agent", "--sysid", "1", "--connect", f"udpout:127.0.0.1:{port}",
               "--config", str(cfg_path), "--swarm", swarm, "--duration", str(duration_s), "--seed", "1",
               "--record", str(work), "--log-format", "json", "--go", "now"]
        cmd += ["--keyring", str(bundle.path)] if secure else ["--insecure"]
        if zenoh_config is not None:
            cmd += ["--zenoh-config", str(zenoh_config)]
        agent = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        proc = psutil.Process(agent.pid)
        steps, cpu0, cpu1, t0, t1, peak_rss, stats = [], None, None, None, None, 0, {}
        assert agent.stdout is not None
        for raw in agent.stdout:
            try:
                peak_rss = max(peak_rss, proc.memory_info().rss)
            except psutil.Error:
                pass
            try:
                ev = json.loads(raw)
            except json.JSONDecodeError:
                continue
            if ev.get("event") == "phase" and ev.get("phase") == "swarming":
                ct = proc.cpu_times()
                cpu0, t0 = ct.user + ct.system, time.time()
            elif ev.get("event") == "phase" and ev.get("phase") == "ending" and cpu0 is not None:
                ct = proc.cpu_times()
                cpu1, t1 = ct.user + ct.system, time.time()
                try:
                    status = Path(f"/proc/{agent.pid}/status").read_text()
                    hwm = [ln for ln in status.splitlines() if ln.startswith("VmHWM")]
                    if hwm:
                        peak_rss = max(peak_rss, int(hwm[0].split()[1]) * 1024)
                except OSError:
                    pass
                agent.send_signal(signal.SIGINT)  # then a second one: no need to wait for the landing
                time.sleep(0.3)
                agent.send_signal(signal.SIGINT)
            elif ev.get("event") == "step":
                steps.append(ev)
            elif ev.get("event") == "stats":
                stats = ev
        agent.wait(timeout=30)
        if cpu0 is None or cpu1 is None or t0 is None or t1 is None or not steps:
            raise RuntimeError("the agent never swarmed (see its record in %s)" % work)
        compute = np.array([s["compute_s"] for s in steps]) * 1e3
        ages = np.array([a for s in steps for a in s["neighbour_age_s"]]) * 1e3
        sends = _tlog_send_times(work / "sysid-1.tlog", t0 + dt_s, t1 - 0.05)
        period = np.diff(sends) * 1e3
        jitter = np.abs(period - 100.0)
        return {
            "swarming_s": t1 - t0,
            "steps": float(len(steps)),
            "neighbours_per_step": float(np.mean([s["neighbours"] for s in steps])),
            "cpu_pct": 100.0 * (cpu1 - cpu0) / (t1 - t0),
            "rss_mb": peak_rss / 2**20,
            "step_p50_ms": float(np.percentile(compute, 50)),
            "step_p99_ms": float(np.percentile(compute, 99)),
            "step_max_ms": float(np.max(compute)),
            "setpoint_period_mean_ms": float(np.mean(period)) if len(period) else float("nan"),
            "jitter_p99_ms": float(np.percentile(jitter, 99)) if len(jitter) else float("nan"),
            "neighbour_age_p50_ms": float(np.percentile(ages, 50)) if len(ages) else float("nan"),
            "neighbour_age_p99_ms": float(np.percentile(ages, 99)) if len(ages) else float("nan"),
            "verified": float(stats.get("bus", {}).get("verified", 0)),
            "superseded": float(stats.get("bus", {}).get("superseded", 0)),
            "rejected": float(stats.get("bus", {}).get("rejected", 0)),
            "received": float(stats.get("neighbours", {}).get("accepted", 0)),
        }
    finally:
        for p in (agent, mock):
            if p is not None and p.poll() is None:
                p.terminate()
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
        if pubs is not None:
            pubs.close()
        shutil.rmtree(work, ignore_errors=True)


def _rows(figures: dict[str, float]) -> list[tuple[str, str, str, bool]]:
    return [
        ("CPU share of one core", f"{figures['cpu_pct']:.2f} %", f"< {TARGETS['cpu_pct']:g} %",
         figures["cpu_pct"] < TARGETS["cpu_pct"]),
        ("peak RSS", f"{figures['rss_mb']:.1f} MB", f"< {TARGETS['rss_mb']:g} MB", figures["rss_mb"] < TARGETS["rss_mb"]),
        ("step compute p50", f"{figures['step_p50_ms']:.3f} ms", "", True),
        ("step compute max", f"{figures['step_max_ms']:.3f} ms", "", True),
        ("step compute p99", f"{figures['step_p99_ms']:.3f} ms", f"< {TARGETS['step_p99_ms']:g} ms",
         figures["step_p99_ms"] < TARGETS["step_p99_ms"]),
        ("setpoint period mean", f"{figures['setpoint_period_mean_ms']:.2f} ms", "", True),
        ("setpoint jitter p99", f"{figures['jitter_p99_ms']:.2f} ms", f"< {TARGETS['jitter_p99_ms']:g} ms",
         figures["jitter_p99_ms"] < TARGETS["jitter_p99_ms"]),
        ("neighbour age used p50", f"{figures['neighbour_age_p50_ms']:.1f} ms", "", True),
        ("neighbour age used p99", f"{figures['neighbour_age_p99_ms']:.1f} ms", "", True),
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m shiner_uav.agent.bench", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=60.0, help="seconds of swarming per run (default 60)")
    parser.add_argument("--dt", type=float, default=0.2,
                        help="rule step period in s (default 0.2: many steps for the percentiles; keep it a "
                             "multiple of the 0.1 s resend period)")
    parser.add_argument("--neighbours", type=int, nargs="+", default=[10], help="neighbour counts (default 10)")
    parser.add_argument("--secure", choices=("on", "off"), nargs="+", default=["off", "on"],
                        help="bus security of the runs (default: off, then on)")
    parser.add_argument("--port", type=int, default=17900, help="UDP port of the mock vehicle")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON (one object per run)")
    args = parser.parse_args(argv)
    if any(n < 1 or n > 254 for n in args.neighbours):
        parser.error("--neighbours must be 1..254")
    from shiner_uav.bus.bench import machine

    results: dict[tuple[int, str], dict[str, float]] = {}
    if not args.json:
        print(f"machine: {machine()}")
    for n in args.neighbours:
        for sec in args.secure:
            load0 = os.getloadavg()[0]
            figures = run_bench(args.duration, args.dt, args.port, neighbours=n, secure=sec == "on")
            figures["load_start"], figures["load_end"] = load0, os.getloadavg()[0]
            results[(n, sec)] = figures
            if args.json:
                print(json.dumps({"neighbours": n, "secure": sec == "on", **figures}))
                continue
            print(f"one agent, 10 Hz telemetry, {n} neighbours at 5 Hz, bus {'signed' if sec == 'on' else 'unsigned'},"
                  f" dt {args.dt:g} s, {figures['swarming_s']:.0f} s swarming, {figures['steps']:.0f} steps, "
                  f"{figures['neighbours_per_step']:.1f} neighbours used per step, {figures['verified']:.0f} "
                  f"signatures verified ({figures['superseded']:.0f} states superseded unverified); load average {figures['load_start']:.1f} -> {figures['load_end']:.1f} on "
                  f"{os.cpu_count()} cores (other processes' load shows up as step and jitter outliers)")
            for name, value, target, ok in _rows(figures):
                print(f"  {name:<24} {value:>12}  {target:<10} {'' if not target else ('ok' if ok else 'MISSED')}")
    if not args.json:
        for n in args.neighbours:
            off, on = results.get((n, "off")), results.get((n, "on"))
            if off and on:
                print(f"{n} neighbours: CPU {on['cpu_pct']:.2f} % signed vs {off['cpu_pct']:.2f} % unsigned "
                      f"(x{on['cpu_pct'] / off['cpu_pct']:.2f}, +{on['cpu_pct'] - off['cpu_pct']:.2f} points for "
                      "signing and verification)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
