"""Real `shiner-uav agent` processes against real `mock-vehicle` processes over UDP, with Zenoh
on loopback. Ports 17000-17999 (this part's range); every process is killed in a finally."""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import pytest

from shiner_uav.config import config_dir
from shiner_uav.field.orchestrator import free_port_block

ORIGIN = "47.397742,8.545594,488.0"
MOCK = shutil.which("mock-vehicle") or str(Path(sys.executable).with_name("mock-vehicle"))
AGENT = [sys.executable, "-m", "shiner_uav.cli", "agent"]

pytestmark = pytest.mark.skipif(not Path(MOCK).exists(), reason="mock-vehicle is not installed")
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


def _sends(tlog: Path) -> list[float]:
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tlog), robust_parsing=True)
    out = []
    while True:
        msg = log.recv_match(type="SET_POSITION_TARGET_LOCAL_NED")
        if msg is None:
            return out
        out.append(msg._timestamp)


FULL = ["connecting", "waiting_healthy", "taking_control", "arming", "takeoff", "ready", "swarming", "ending",
        "landing", "done"]


def test_three_vehicles_fly_from_the_ground_to_landing(procs, tmp_path):
    port = free_ports(3, 17000, 17300)
    swarm = f"it-{uuid.uuid4().hex[:8]}"
    # the agents listen (udpin) and the mock sends to them: garbage can reach the agents' port
    # the realistic cold boot (issue 8): the three agents, on both backends, wait for the EKF
    procs.mock(port, tmp_path, count=3, layout=[[0.0, 0.0], [6.0, 0.0], [0.0, 6.0]], kind="udpout", boot_scale=1.0)
    cfg = _config(tmp_path)
    # a mixed swarm: agent 3 uses the mavsdk backend; agent 2's clock is 5.3 s behind (a Pi without RTC/NTP)
    agents = {i: procs.agent(i, port + i - 1, cfg, swarm, tmp_path / "rec", "--steps", "6", "--wait-swarm", "3",
                             "--backend", "mavsdk" if i == 3 else "pymavlink", kind="udpin",
                             *(["--fault-clock-offset-s", "-5.3"] if i == 2 else []))
              for i in (1, 2, 3)}
    # hostile input while they fly: garbage on agent 1's MAVLink port, bad payloads on Zenoh
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    import zenoh

    from shiner_uav.bus.zenoh_bus import load_zenoh_config

    session = zenoh.open(load_zenoh_config(None)[0])
    try:
        try:
            agents[1].wait_for(lambda ev: len([e for e in ev if e.get("event") == "step"]) >= 1, 120)  # a 40 s cold boot first
        except AssertionError:
            raise AssertionError({i: (a.phases(), a.of("failsafe"), a.of("info"), a.proc.poll()) for i, a in agents.items()})
        for _ in range(20):
            sock.sendto(b"\xfd\x09garbage-not-mavlink\xfe\x00" * 4, ("127.0.0.1", port))
            session.put(f"shiner/{swarm}/state/9", b"\x93\x01\x02garbage")
            session.put(f"shiner/{swarm}/state/8", bytes([0x9c, 1, 7]) + b"\x00" * 40)
            time.sleep(0.05)
        codes = {i: a.wait(60) for i, a in agents.items()}
    finally:
        session.close()
        sock.close()
    assert codes == {1: 0, 2: 0, 3: 0}, {i: a.of("exit") for i, a in agents.items()}
    for i, a in agents.items():
        assert a.phases() == FULL
        steps = a.of("step")
        assert [s["k"] for s in steps] == list(range(6))
        assert max(s["neighbours"] for s in steps) == 2  # heard both others over Zenoh
        assert all(set(e) >= {"t", "sysid", "event"} and e["sysid"] == i for e in a.events)
        assert (tmp_path / "rec" / f"sysid-{i}.jsonl").exists() and (tmp_path / "rec" / f"sysid-{i}.tlog").exists()
    # the three started stepping together (the log's stamps are the real clock, even agent 2's)
    starts = [a.of("step")[0]["t"] for a in agents.values()]
    assert max(starts) - min(starts) < 0.3
    # agent 2, 5.3 s off, used both neighbours (asserted above) and said why it could
    said = [e["message"] for e in agents[2].of("info") if "clock" in e.get("message", "")]
    assert said and "-5.3 s off the autopilot's GPS time" in said[0]
    stats = agents[1].of("stats")[-1]
    assert stats["link"]["bad_packets"] > 0
    assert stats["neighbours"]["malformed"] > 0
    events = _events(tmp_path / "events.jsonl")
    for i in (1, 2, 3):
        mine = [e["event"] for e in events if e["sysid"] == i]
        assert "takeoff" in mine and "land" in mine and mine[-1] == "disarm"
    # separated vertically while swarming: each at its own layer (3 + (i - 1) m)
    with (tmp_path / "truth.csv").open() as fh:
        rows = [r for r in csv.DictReader(fh) if r["mode"] == "GUIDED"]
    for i in (1, 2, 3):
        alts = [-float(r["down_m"]) for r in rows if int(r["sysid"]) == i]
        assert abs(max(alts) - (3.0 + (i - 1))) < 1.0


# Each failsafe test runs one (backend, autopilot) pair by default; SHINER_AGENT_MATRIX=1 runs all four.
_PAIRS = [("pymavlink", "ardupilot"), ("mavsdk", "ardupilot"), ("pymavlink", "px4"), ("mavsdk", "px4")]
MATRIX = _PAIRS if os.environ.get("SHINER_AGENT_MATRIX") else None


@pytest.mark.parametrize("backend,autopilot", MATRIX or [("pymavlink", "ardupilot")])
def test_pilot_mode_change_mid_flight_stops_the_agent_sending(procs, tmp_path, backend, autopilot):
    from pymavlink import mavutil

    port = free_ports(2, 17300, 17500)
    gcs_port = port + 1
    swarm = f"it-{uuid.uuid4().hex[:8]}"
    procs.mock(port, tmp_path, extra=("--mavlink", f"udpin:127.0.0.1:{gcs_port}", "--autopilot", autopilot))
    cfg = _config(tmp_path, failsafe={"pilot_mode_change": "exit"})
    agent = procs.agent(1, port, cfg, swarm, tmp_path / "rec", "--steps", "100", "--backend", backend)
    agent.wait_for(lambda ev: len([e for e in ev if e.get("event") == "step"]) >= 2, 45)
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{gcs_port}", source_system=255, source_component=190)
    # the pilot's hold mode: ArduPilot LOITER (5); PX4 AUTO.LOITER (main 4, sub 3), named HOLD
    params, name = ((1, 5, 0), "LOITER") if autopilot == "ardupilot" else ((1, 4, 3), "HOLD")
    try:
        gcs.mav.heartbeat_send(6, 8, 0, 0, 0)  # a GCS
        gcs.wait_heartbeat(timeout=5)
        t_switch = time.time()
        for _ in range(3):
            gcs.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0, *params, 0, 0, 0, 0)
            time.sleep(0.2)
        code = agent.wait(15)
    finally:
        gcs.close()
    assert code == 3
    fs = [f for f in agent.of("failsafe") if f["kind"] == "pilot_mode_change"]
    assert fs and fs[0]["action"] == "exit"
    mode_change = [e for e in _events(tmp_path / "events.jsonl") if e["event"] == "mode_change" and
                   e.get("mode") == name]
    assert mode_change
    t_mode = mode_change[0]["unix_s"]
    assert t_mode >= t_switch - 0.5
    sends = _sends(tmp_path / "rec" / "sysid-1.tlog")  # both backends log what the agent sent
    # the mode is only known from the 1 Hz HEARTBEAT: the agent stops within a heartbeat + one tick
    assert sends and not [s for s in sends if s > t_mode + 2.0]
    events = _events(tmp_path / "events.jsonl")
    assert not [e for e in events if e["event"] == "mode_change" and e["unix_s"] > t_mode
                and e["mode"] != name]  # never fought: nobody switched it back


@pytest.mark.parametrize("backend,autopilot", MATRIX or [("pymavlink", "ardupilot")])
def test_sigkill_mid_flight_vehicle_brakes_on_its_own_timeout(procs, tmp_path, backend, autopilot):
    port = free_ports(1, 17500, 17700)
    swarm = f"it-{uuid.uuid4().hex[:8]}"
    timeout_param = "GUID_TIMEOUT=1.5" if autopilot == "ardupilot" else "COM_OF_LOSS_T=1.0"
    procs.mock(port, tmp_path, extra=("--param", timeout_param, "--autopilot", autopilot))
    cfg = _config(tmp_path, rule={"c1": 0.5})  # brisk steps: the vehicle is moving when killed
    agent = procs.agent(1, port, cfg, swarm, tmp_path / "rec", "--steps", "100", "--backend", backend)
    agent.wait_for(lambda ev: len([e for e in ev if e.get("event") == "step"]) >= 3, 45)
    t_kill = time.time()
    os.kill(agent.proc.pid, signal.SIGKILL)
    agent.wait(10)
    time.sleep(4.0)
    events = _events(tmp_path / "events.jsonl")
    kind = "guided_timeout" if autopilot == "ardupilot" else "offboard_loss"
    timeouts = [e for e in events if e["event"] == kind]
    assert timeouts, [e["event"] for e in events]
    assert t_kill < timeouts[0]["unix_s"] < t_kill + 1.5 + 1.0
    with (tmp_path / "truth.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    hover_mode = "GUIDED" if autopilot == "ardupilot" else "HOLD"  # PX4: COM_OBL_RC_ACT 0 = hold
    for r in rows[-5:]:  # braked to a hover, still flying
        assert abs(float(r["vn_mps"])) < 0.2 and abs(float(r["ve_mps"])) < 0.2
        assert r["mode"] == hover_mode and -float(r["down_m"]) > 2.0


@pytest.mark.parametrize("backend,autopilot", MATRIX or [("pymavlink", "ardupilot")])
def test_gps_loss_on_the_strict_mock_holds_then_lands(procs, tmp_path, backend, autopilot):
    """The mock's GPS loss as a real autopilot reports it (fix 1, 0 satellites, the EKF's absolute
    position gone, GLOBAL_POSITION_INT still coming, frozen; ArduCopter's EKF failsafe lands it ~6 s
    later, PX4 lands at once from Offboard): the agent holds, then the vehicle lands, exit 4."""
    port = free_ports(1, 17500, 17700)
    faults = tmp_path / "faults.toml"
    faults.write_text("[vehicle.1]\ngps_loss = [[12.0, 200.0]]\n")
    procs.mock(port, tmp_path, extra=("--autopilot", autopilot, "--faults", str(faults)))
    cfg = _config(tmp_path)
    agent = procs.agent(1, port, cfg, f"it-{uuid.uuid4().hex[:8]}", tmp_path / "rec", "--steps", "200",
                        "--backend", backend)
    code = agent.wait(90)
    assert code == 4, (agent.phases(), agent.of("failsafe"), agent.of("exit"))
    held = [f for f in agent.of("failsafe") if f["action"] == "hold"]
    assert held and held[0]["kind"] in ("gps_lost", "position_stale")
    assert [f for f in agent.of("failsafe") if f["action"] == "land"]
    assert agent.phases()[-2:] == ["landing", "done"] and "swarming" in agent.phases()
    events = [e["event"] for e in _events(tmp_path / "events.jsonl")]
    assert "ekf_gps_lost" in events and [e for e in events if e in ("arm", "disarm")][-1] == "disarm"
    mode_changes = [e for e in _events(tmp_path / "events.jsonl") if e["event"] == "mode_change"]
    assert mode_changes[-1]["mode"] == "LAND"


def test_px4_flight_with_the_mavsdk_backend(procs, tmp_path):
    port = free_ports(1, 17700, 17900)
    swarm = f"it-{uuid.uuid4().hex[:8]}"
    procs.mock(port, tmp_path, extra=("--autopilot", "px4"), boot_scale=1.0)  # PX4's realistic boot (~13 s)
    cfg = _config(tmp_path)
    agent = procs.agent(1, port, cfg, swarm, tmp_path / "rec", "--steps", "3", "--backend", "mavsdk")
    code = agent.wait(60)
    assert code == 0, (agent.phases(), agent.of("exit"))
    assert agent.phases() == FULL
    events = _events(tmp_path / "events.jsonl")
    modes = [e["mode"] for e in events if e["event"] == "mode_change"]
    assert modes[0] == "OFFBOARD" and "LAND" in modes
    assert [e["event"] for e in events if e["event"] in ("arm", "disarm")] == ["arm", "disarm"]
    assert not [e for e in events if e["event"] == "offboard_loss"]


def test_signed_link_from_the_command_line_reaches_a_signed_mock(procs, tmp_path):
    from pymavlink import mavutil

    port = free_ports(1, 17700, 17900)
    key = tmp_path / "mavlink.key"
    key.write_text("a1" * 32 + "\n")
    procs.mock(port, tmp_path, extra=("--signing-key", str(key)))
    cfg = _config(tmp_path)
    agent = procs.agent(1, port, cfg, f"it-{uuid.uuid4().hex[:8]}", tmp_path / "rec", "--signing-key", str(key),
                        "--go", "operator")
    agent.wait_for(lambda ev: "waiting_go" in [e.get("phase") for e in ev], 45)  # healthy: streams came
    agent.proc.send_signal(signal.SIGTERM)
    assert agent.wait(20) == 0
    assert agent.of("exit")[-1]["reason"] == "SIGTERM before take-off"
    log = mavutil.mavlink_connection(str(tmp_path / "rec" / "sysid-1.tlog"), robust_parsing=True)
    ours = []
    while (msg := log.recv_match(type=["HEARTBEAT", "COMMAND_LONG"])) is not None:
        if msg.get_srcComponent() == 191:
            ours.append(msg)
    assert ours and all(m.get_header().incompat_flags & 0x01 for m in ours)  # everything the agent sent was signed


def test_defaults_meet_mock_vehicle_sysid_3_and_agent_go_now_fly_from_a_cold_boot(procs, tmp_path):
    """`mock-vehicle --sysid 3` and `shiner-uav agent --sysid 3 --connect ... --go now`, on their
    defaults (realistic ArduPilot cold boot, the mock's Canberra origin, no reference point in the
    shipped agent.toml, the mock's default sensor field); only the port is not the default, and the
    run is shortened with --duration (the default run length has a test of its own)."""
    port = free_ports(1, 17500, 17700)
    proc = subprocess.Popen([MOCK, "--sysid", "3", "--mavlink", f"udpin:127.0.0.1:{port}", "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    procs.procs.append(proc)
    assert "ready" in (proc.stdout.readline() if proc.stdout else "")
    args = [*AGENT, "--sysid", "3", "--connect", f"udpout:127.0.0.1:{port}", "--go", "now", "--log-format", "json",
            "--duration", "10", "--swarm", f"it-{uuid.uuid4().hex[:8]}"]
    agent = Agent(subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    procs.procs.append(agent.proc)
    code = agent.wait(240)
    assert code == 0, (agent.phases(), agent.of("exit"), agent.of("waiting")[-3:])
    assert agent.phases() == FULL
    said = " ".join(" ".join(w["for"]) for w in agent.of("waiting"))
    assert "GPS 3D fix" in said and "EKF position" in said  # it waited for the boot, and said so
    assert any(m["message"].startswith("no reference point configured: using this vehicle's home")
               for m in agent.of("info"))
    start = agent.events[0]["t"]
    takeoff = next(e["t"] for e in agent.events if e.get("phase") == "takeoff")
    assert takeoff - start > 30.0  # the realistic boot: EKF using GPS at ~40 s
    steps = agent.of("step")
    assert len(steps) >= 9 and max(s["brightness"] for s in steps) > 0.0



@pytest.mark.parametrize("sections,needle", [
    ({"reference": {"lat_deg": -35.27, "lon_deg": 149.1652, "alt_m": 584.0}, "fence": {"kind": "none"}},
     "from the reference point"),  # ~10 km north of the mock's origin
    ({"hard_limits": {"ceiling_m": 3.5}}, "is above the ceiling"),  # sysid 1's layer is 3 m: sysid 2's 4 m
    ({"fence": {"kind": "circle", "center_ne_m": [500.0, 0.0], "radius_m": 100.0}}, "outside the fence"),
], ids=["far", "ceiling", "fence"])
def test_hard_limits_refuse_before_arming_on_the_mock_in_one_line(procs, tmp_path, sections, needle):
    port = free_ports(2, 17700, 17900)
    procs.mock(port, tmp_path, count=2, layout=[[0.0, 0.0], [8.0, 0.0]])
    cfg = _config(tmp_path, **sections)
    agent = procs.agent(2, port + 1, cfg, f"it-{uuid.uuid4().hex[:8]}", tmp_path / "rec", "--steps", "5")
    assert agent.wait(60) == 6, (agent.phases(), agent.of("exit"))
    reason = agent.of("exit")[-1]["reason"]
    assert needle in reason and "\n" not in reason, reason
    assert not {"arming", "takeoff", "swarming"} & set(agent.phases())  # refused before it took control
