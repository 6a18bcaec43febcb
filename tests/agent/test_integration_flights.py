"""Whole flights of real `shiner-uav agent` processes on real `mock-vehicle` processes (processes.py):
a mixed three-vehicle swarm under hostile input from a realistic cold boot, PX4 with the mavsdk
backend, and both programs on their defaults."""

from __future__ import annotations

import csv
import socket
import subprocess
import time
import tomllib
import uuid

from .processes import AGENT, MOCK, Agent, _config, _events, free_ports, needs_mock, procs  # noqa: F401 (procs is a fixture)

pytestmark = needs_mock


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
    # the three step on the same grid (the log's stamps are the real clock, even agent 2's, whose
    # clock is 5.3 s off): each agent starts on the first grid point 0.5 s after it heard the last
    # READY, so one that heard it late (a loaded machine) starts a slot later, on the same grid
    dt_s = tomllib.loads(cfg.read_text())["rule"]["dt_s"]
    starts = [a.of("step")[0]["t"] for a in agents.values()]
    phases = [(t - min(starts)) % dt_s for t in starts]
    assert all(min(ph, dt_s - ph) < 0.3 for ph in phases), starts
    assert max(starts) - min(starts) < dt_s + 0.3, starts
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
