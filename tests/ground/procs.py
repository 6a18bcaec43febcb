"""Real processes for the ground tests: mock-vehicle, `shiner-uav agent`, `shiner-uav swarm|preflight`, and
a listen-only Zenoh observer of the swarm's states (verified with the roster). Ports 18000-18999."""

from __future__ import annotations

import json
import math
import random
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

MOCK = [sys.executable, "-m", "mock_vehicle"]  # the mock importable here (PYTHONPATH reaches the children too)
CLI = [sys.executable, "-m", "shiner_uav.cli"]
ORIGIN = (47.397742, 8.545594, 488.0)
ORIGIN_TEXT = ",".join(map(str, ORIGIN))


def mock_boot_params() -> list[str]:
    """`--param MOCK_BOOT_SCALE=0.05`: a 2 s boot where the boot is not the subject."""
    return ["--param", "MOCK_BOOT_SCALE=0.05"]


def free_udp_block(n: int, lo: int = 18000, hi: int = 18900) -> int:
    """The first port of n consecutive free UDP ports in [lo, hi), from a random start."""
    starts = list(range(lo, hi - n, n))
    random.shuffle(starts)
    for start in starts:
        socks = []
        try:
            for port in range(start, start + n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", port))
            return start
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    pytest.skip(f"no {n} free UDP ports in {lo}-{hi}")


class Proc:
    """A process whose stdout lines (JSON where they parse) are read on a thread."""

    def __init__(self, argv: list[str], name: str) -> None:
        self.name = name
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.lines: list[str] = []
        self.events: list[dict] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line)
            try:
                ev = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(ev, dict):
                self.events.append(ev)

    def wait_for(self, predicate, timeout_s: float, what: str = "") -> None:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if predicate(self.events):
                return
            if self.proc.poll() is not None and not self._reader.is_alive():
                break
            time.sleep(0.05)
        if not predicate(self.events):
            pytest.fail(f"{self.name}: {what or 'condition'} not met; phases {self.phases()}, "
                        f"exit {self.proc.poll()}, stderr {self.stderr()[-1500:]!r}")

    def stderr(self) -> str:
        if self.proc.poll() is not None and self.proc.stderr is not None:
            try:
                return self.proc.stderr.read()
            except ValueError:
                return ""
        return ""

    def phases(self) -> list[str]:
        return [e["phase"] for e in self.events if e.get("event") == "phase"]

    def of(self, kind: str) -> list[dict]:
        return [e for e in self.events if e.get("event") == kind]


class Procs:
    """Every process started, killed at the end."""

    def __init__(self) -> None:
        self.all: list[Proc] = []

    def start(self, argv: list[str], name: str) -> Proc:
        p = Proc(argv, name)
        self.all.append(p)
        return p

    def mock(self, port: int, count: int, *extra: str, layout: list | None = None, tmp: Path | None = None) -> Proc:
        return self.mock_at(port, count, "--sysid", "1", "--origin", ORIGIN_TEXT, *mock_boot_params(), *extra,
                            layout=layout, tmp=tmp)

    def mock_at(self, port: int, count: int, *extra: str, layout: list | None = None, tmp: Path | None = None) -> Proc:
        """mock-vehicle with exactly these flags (and the port, count, --quiet)."""
        argv = [*MOCK, "--count", str(count), "--mavlink", f"udpin:127.0.0.1:{port}", "--quiet", *extra]
        if layout is not None:
            assert tmp is not None
            path = tmp / "layout.toml"
            path.write_text("spawn_ne_m = " + json.dumps(layout) + "\n")
            argv += ["--layout", str(path)]
        p = self.start(argv, "mock")
        end = time.monotonic() + 30
        while time.monotonic() < end and not any("ready" in ln for ln in p.lines):
            if p.proc.poll() is not None:
                pytest.fail(f"mock-vehicle exited: {p.stderr()[-1500:]}")
            time.sleep(0.05)
        return p

    def close(self) -> None:
        for p in self.all:
            if p.proc.poll() is None:
                p.proc.kill()
        for p in self.all:
            try:
                p.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass
            for stream in (p.proc.stdout, p.proc.stderr):
                if stream is not None:
                    stream.close()


def run_cli(*args: str, timeout_s: float = 60) -> subprocess.CompletedProcess:
    """`shiner-uav ARGS` to completion."""
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=timeout_s)


class StateListener:
    """Listens to shiner/<swarm>/state/* in this process (its own Zenoh session), verifies each
    payload with the roster, and keeps (unix receive time, StateMessage) per sysid."""

    def __init__(self, swarm: str, roster) -> None:
        import zenoh

        from shiner_uav.bus.security import Verifier
        from shiner_uav.bus.zenoh_bus import load_zenoh_config

        self.swarm = swarm
        self.verifier = Verifier(swarm, roster, verify_rate_hz=1000.0, verify_burst=1000.0)
        self.states: dict[int, list] = {}
        self._lock = threading.Lock()
        cfg, _ = load_zenoh_config(None)
        self.session = zenoh.open(cfg)
        self.sub = self.session.declare_subscriber(f"shiner/{swarm}/state/*", self._on)

    def _on(self, sample) -> None:
        from shiner_uav.bus.security import Rejected
        from shiner_uav.bus.wire import WireError, decode_state, sysid_from_key

        key, payload = str(sample.key_expr), sample.payload.to_bytes()
        now = time.time()
        with self._lock:
            try:
                body = self.verifier.verify(key, payload, time.monotonic(), now)
                msg = decode_state(body, sysid_from_key(key), now)
            except (Rejected, WireError):
                return
            self.states.setdefault(msg.sysid, []).append((now, msg))

    def speeds(self, sysid: int, t0: float, t1: float) -> list[float]:
        """Horizontal speeds (m/s, as the autopilot reports them) of sysid's states heard in [t0, t1]."""
        with self._lock:
            return [math.hypot(m.vn_mps, m.ve_mps) for t, m in self.states.get(sysid, []) if t0 <= t <= t1]

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()
