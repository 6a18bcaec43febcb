"""Failsafes in flight with real `shiner-uav agent` and `mock-vehicle` processes (processes.py): the
pilot takes the vehicle, the agent is killed (the autopilot's own timeout brakes), the GPS is lost."""

from __future__ import annotations

import csv
import os
import signal
import time
import uuid
from pathlib import Path

import pytest

from .processes import _config, _events, free_ports, needs_mock, procs  # noqa: F401 (procs is a fixture)

pytestmark = needs_mock


def _sends(tlog: Path) -> list[float]:
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tlog), robust_parsing=True)
    out = []
    while True:
        msg = log.recv_match(type="SET_POSITION_TARGET_LOCAL_NED")
        if msg is None:
            return out
        out.append(msg._timestamp)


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
