"""Real `shiner-uav agent` and `mock-vehicle` processes for the agent's integration tests: over UDP,
with Zenoh on loopback. Ports 17000-17999 (this part's range); every process is killed in a finally."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from shiner_uav.config import config_dir
from shiner_uav.field.orchestrator import free_port_block

ORIGIN = "47.397742,8.545594,488.0"
MOCK = shutil.which("mock-vehicle") or str(Path(sys.executable).with_name("mock-vehicle"))
AGENT = [sys.executable, "-m", "shiner_uav.cli", "agent"]

needs_mock = pytest.mark.skipif(not Path(MOCK).exists(), reason="mock-vehicle is not installed")
FAST_BOOT = 0.05  # MOCK_BOOT_SCALE where the boot is not the subject: the EKF uses GPS at 2 s


def _config(tmp_path: Path, **sections: dict) -> Path:
    """configs/agent.toml with low altitude layers (fast flights) and the given overrides."""
    from shiner_uav.config import load_toml
    import msgspec
    from shiner_uav.agent.config import agent_config_from_dict

    table, _ = load_toml(config_dir() / "agent.toml", "agent")
    lat, lon, alt = (float(x) for x in ORIGIN.split(","))
    table["reference"] = {"lat_deg": lat, "lon_deg": lon, "alt_m": alt}
    # low layers for quick flights (a test rig, not separation a real swarm could rely on)
    table["layer"].update({"base_m": 3.0, "spacing_m": 1.0, "tolerance_m": 0.5})
    table["timeouts"].update({"wait_swarm_s": 30.0})
    for name, values in sections.items():
        table[name].update(values)
    agent_config_from_dict(table)  # valid
    path = tmp_path / "agent.toml"
    lines = []
    for name, values in table.items():
        lines.append(f"[{name}]")
        for key, value in values.items():
            lines.append(f"{key} = {json.dumps(value)}")
    path.write_text("\n".join(lines) + "\n")
    del msgspec
    return path


class Procs:
    """Started processes, all killed at the end."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen] = []

    def mock(self, port: int, tmp_path: Path, count: int = 1, extra: tuple[str, ...] = (),
             layout: list[list[float]] | None = None, kind: str = "udpin",
             boot_scale: float = FAST_BOOT) -> subprocess.Popen:
        """A mock process; boot_scale 1.0 is the realistic cold boot (~40 s on ArduPilot, ~13 s on
        PX4), FAST_BOOT for the tests whose subject is not the boot."""
        if boot_scale != 1.0:
            extra = (*extra, "--param", f"MOCK_BOOT_SCALE={boot_scale:g}")
        args = [MOCK, "--sysid", "1", "--count", str(count), "--mavlink", f"{kind}:127.0.0.1:{port}",
                "--origin", ORIGIN, "--field", "cone", "--events", str(tmp_path / "events.jsonl"),
                "--record", str(tmp_path / "truth.csv"), "--quiet", *extra]
        px4 = "px4" in extra
        args += ["--param", "MPC_LAND_SPEED=2.0" if px4 else "LAND_SPEED=200"]  # quick landings
        if layout is not None:
            lay = tmp_path / "layout.toml"
            lay.write_text("spawn_ne_m = " + json.dumps(layout) + "\n")
            args += ["--layout", str(lay)]
        proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.procs.append(proc)
        line = proc.stdout.readline() if proc.stdout else ""
        assert "ready" in line, (line, proc.stderr.read() if proc.poll() is not None and proc.stderr else "")
        return proc

    def agent(self, sysid: int, port: int, cfg: Path, swarm: str, record: Path, *extra: str,
              kind: str = "udpout") -> "Agent":
        args = [*AGENT, "--sysid", str(sysid), "--connect", f"{kind}:127.0.0.1:{port}", "--config", str(cfg),
                "--swarm", swarm, "--seed", "3", "--record", str(record), "--log-format", "json", *extra]
        if "--go" not in extra:
            args += ["--go", "now"]
        if "--keyring" not in extra and "--insecure" not in extra:
            args += ["--insecure"]  # an operated flight must choose; these are local test runs
        proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.procs.append(proc)
        return Agent(proc)

    def close(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.kill()
        for p in self.procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass
            for stream in (p.stdout, p.stderr):
                if stream is not None:
                    stream.close()


class Agent:
    """An agent process whose JSON events are read on a thread."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.proc = proc
        self.events: list[dict] = []
        self.stderr = ""
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            try:
                self.events.append(json.loads(line))
            except json.JSONDecodeError:
                self.events.append({"event": "garbage", "line": line})

    def wait_for(self, predicate, timeout_s: float) -> None:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if predicate(self.events):
                return
            if self.proc.poll() is not None and not self._reader.is_alive():
                break
            time.sleep(0.05)
        assert predicate(self.events), (self.phases(), self.of("failsafe"), self.proc.poll(), self._stderr())

    def wait(self, timeout_s: float) -> int:
        try:
            code = self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            pytest.fail(f"agent still running: phases {self.phases()}")
        self._reader.join(timeout=5)
        return code

    def _stderr(self) -> str:
        if self.proc.poll() is not None and self.proc.stderr is not None:
            return self.proc.stderr.read()[-2000:]
        return ""

    def phases(self) -> list[str]:
        return [e["phase"] for e in self.events if e.get("event") == "phase"]

    def of(self, kind: str) -> list[dict]:
        return [e for e in self.events if e.get("event") == kind]


def free_ports(n: int, lo: int, hi: int) -> int:
    """n consecutive free UDP ports in [lo, hi) from a random start, so that two runs of this
    suite at once (a developer and CI) rarely pick the same block."""
    try:
        return free_port_block(n, lo, hi)
    except RuntimeError:
        pytest.skip(f"no {n} free UDP ports in {lo}-{hi}")


@pytest.fixture
def procs():
    p = Procs()
    try:
        yield p
    finally:
        p.close()


def _events(path: Path) -> list[dict]:
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
