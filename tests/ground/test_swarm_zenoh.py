"""`shiner-uav swarm` over Zenoh with real signed agent processes against a mock-vehicle process:
go (with the reference point) -> status -> hold (every vehicle stops within 2 s: the velocities the
autopilots report, heard on the bus) -> resume -> land (every vehicle lands, acknowledged by all)."""

from __future__ import annotations

import json
import signal
import subprocess
import time
import uuid

import pytest

from shiner_uav.keys.keyring import Keyring

from .procs import CLI, ORIGIN_TEXT, Procs, StateListener, free_udp_block, run_cli

SYSIDS = (1, 2, 3)


def _agent_config(tmp) -> str:
    """The shipped agent.toml (no reference point: the go brings it) with one low layer for quick
    flights (a test rig: vehicles apart horizontally), fast steps and a fence around the field."""
    text = (__import__("shiner_uav.config", fromlist=["config_dir"]).config_dir() / "agent.toml").read_text()
    text = text.replace("base_m = 10.0", "base_m = 4.0").replace("count = 4", "count = 1")
    text = text.replace("dt_s = 1.0", "dt_s = 0.5")
    path = tmp / "agent.toml"
    path.write_text(text)
    return str(path)


@pytest.fixture
def procs():
    p = Procs()
    try:
        yield p
    finally:
        p.close()


def _swarm(*args: str) -> dict:
    res = run_cli("swarm", *args, "--json", timeout_s=90)
    assert res.returncode in (0, 1), res.stderr
    out = json.loads(res.stdout)
    out["_rc"] = res.returncode
    out["_stderr"] = res.stderr
    return out


def test_go_hold_resume_land_over_zenoh_every_vehicle_acknowledges_stops_and_lands(procs, tmp_path):
    swarm = f"gt-{uuid.uuid4().hex[:8]}"
    ring = Keyring.create(tmp_path / "keys", swarm, list(SYSIDS))
    port = free_udp_block(len(SYSIDS))
    procs.mock(port, len(SYSIDS), layout=[[0.0, 0.0], [9.0, 0.0], [0.0, 9.0]], tmp=tmp_path)
    cfg = _agent_config(tmp_path)
    agents = {}
    for s in SYSIDS:
        bundle = ring.export_bundle(s, tmp_path / f"drone-{s}")
        agents[s] = procs.start([*CLI, "agent", "--sysid", str(s), "--connect", f"udpout:127.0.0.1:{port + s - 1}",
                                 "--config", cfg, "--keyring", str(bundle.path), "--duration", "300",
                                 "--wait-swarm", "3", "--log-format", "json", "--seed", "2"], f"agent-{s}")
    listener = StateListener(swarm, ring.roster())
    try:
        for s, a in agents.items():
            a.wait_for(lambda ev: "waiting_go" in [e.get("phase") for e in ev], 60, "waiting for the go")
        keys = ["--keyring", str(ring.path)]
        go = _swarm("go", *keys, "--reference", ORIGIN_TEXT, "--timeout", "10")
        assert go["ok"] and go["accepted"] == list(SYSIDS) and go["expected_from"] == "the roster", go
        assert all(a["detail"] == "go: taking off" for a in go["acks"].values())
        for a in agents.values():
            a.wait_for(lambda ev: len([e for e in ev if e.get("event") == "step"]) >= 8, 90, "8 steps")

        status = _swarm("status", *keys, "--once")
        assert status["_rc"] == 0 and status["missing"] == []
        rows = {v["sysid"]: v for v in status["vehicles"]}
        assert sorted(rows) == list(SYSIDS)
        for v in rows.values():
            assert v["phase"] == "swarming" and v["armed"] and v["neighbours"] == 2 and v["state"] == "ok"
            assert v["relative_alt_m"] > 3.0 and v["battery_pct"] is not None and v["gps_fix"] >= 3

        live = subprocess.Popen([*CLI, "swarm", "status", *keys, "--json"], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        time.sleep(4.0)
        live.send_signal(signal.SIGINT)  # Ctrl-C ends the live table: exit 0
        out, err = live.communicate(timeout=20)
        assert live.returncode == 0, err
        frames = [json.loads(line) for line in out.splitlines() if line.strip()]
        assert len(frames) >= 2 and all(sorted(v["sysid"] for v in f["vehicles"]) == list(SYSIDS) for f in frames[1:])

        moving_until = time.time()
        hold = _swarm("hold", *keys)
        assert hold["ok"], hold
        assert all(a["detail"] == "holding: stopped where it is" and a["phase"] == "hold"
                   for a in hold["acks"].values())
        t_hold = hold["sent_unix_s"]
        time.sleep(3.5)
        for s in SYSIDS:
            before = listener.speeds(s, moving_until - 4.0, moving_until)
            after = listener.speeds(s, t_hold + 2.0, t_hold + 3.5)
            assert before and max(before) > 0.3, (s, before)  # it was flying the rule
            assert len(after) >= 5 and max(after) < 0.1, (s, after)  # stopped within 2 s of the hold
        steps_held = {s: len(a.of("step")) for s, a in agents.items()}

        resume = _swarm("resume", *keys)
        assert resume["ok"] and all(a["detail"] == "resuming swarming" for a in resume["acks"].values()), resume
        for s, a in agents.items():
            a.wait_for(lambda ev, n=steps_held[s]: len([e for e in ev if e.get("event") == "step"]) >= n + 4, 30,
                       "steps after resume")

        land = _swarm("land", *keys)
        assert land["ok"] and land["accepted"] == list(SYSIDS) and land["silent"] == [], land
        assert all(a["detail"] == "landing" for a in land["acks"].values())
        for s, a in agents.items():
            assert a.proc.wait(timeout=90) == 0, (s, a.phases()[-5:], a.of("exit"))
            assert a.phases()[-3:] == ["ending", "landing", "done"]
            assert a.of("exit")[-1]["reason"] == "operator land"
            ops = [(e["kind"], e["accepted"]) for e in a.of("operator")]
            assert ops == [("go", True), ("hold", True), ("resume", True), ("land", True)], ops
    finally:
        listener.close()
