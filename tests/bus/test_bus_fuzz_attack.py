"""The fuzz and attack scripts against stand-in agents over real Zenoh on loopback."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from shiner_uav.keys.keyring import Keyring

STANDIN = str(Path(__file__).with_name("standin_agent.py"))
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


def start(swarm: str, sysid: int, duration_s: float, keyring: Path | None) -> subprocess.Popen:
    cmd = [sys.executable, STANDIN, swarm, str(sysid), str(duration_s)] + ([str(keyring)] if keyring else [])
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    line = proc.stdout.readline().strip()
    assert line == "ready", proc.stderr.read()
    return proc


def finish(proc: subprocess.Popen) -> dict:
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    return json.loads(out.strip().splitlines()[-1])


@pytest.fixture
def keyring(tmp_path) -> tuple[str, Path]:
    swarm = f"f{uuid.uuid4().hex[:8]}"
    return swarm, Keyring.create(tmp_path / "ring", swarm, [1, 2, 3]).path


def test_fuzz_leaves_a_secure_agent_alive_flying_and_untouched(keyring):
    swarm, ring = keyring
    agent = start(swarm, 3, 11.0, ring)
    r = subprocess.run([sys.executable, "-m", "shiner_uav.bus.fuzz", "--swarm", swarm, "--count", "6000",
                        "--rate", "3000", "--target", "3", "--keyring", str(ring), "--settle", "2", "--json"],
                       capture_output=True, text=True, timeout=120, env=ENV)
    result = json.loads(r.stdout.strip().splitlines()[-1])
    report = finish(agent)
    assert r.returncode == 0 and result["ok"], (result, r.stderr)
    assert result["total"] == 6000
    assert set(result["sent"]) == {"random_bytes", "mutated", "extreme", "wrong_length", "forged_signature",
                                   "bad_key"}
    assert report["used"] == [] and report["table"]["accepted"] == 0  # nothing reached the table
    assert report["endpoint"]["commands"] == 0
    assert report["bus"]["rejected"] > 3000, report["bus"]


def test_attack_changes_nothing_on_a_secure_swarm(keyring, tmp_path):
    swarm, ring = keyring
    agents = [start(swarm, s, 9.0, ring) for s in (1, 2)]
    out = tmp_path / "attack.json"
    r = subprocess.run([sys.executable, "-m", "shiner_uav.bus.attack", "--swarm", swarm, "--duration", "5",
                        "--flood-rate", "2000", "--out", str(out), "--wait", "10"],
                       capture_output=True, text=True, timeout=120, env=ENV)
    assert r.returncode == 0, r.stderr
    attack = json.loads(out.read_text())
    reports = [finish(a) for a in agents]
    assert attack["real_sysids_heard"] == [1, 2] and attack["impersonated_sysids"] == [1, 2]
    assert attack["phantom_sysids"] == [200, 201] and attack["flood_rate_achieved_per_s"] > 1000
    for kind in ("phantom_unsigned", "phantom_forged", "impersonation_forged", "replay", "forged_land_signed",
                 "forged_go_unsigned", "flood_forged", "flood_junk"):
        assert attack["sent"].get(kind, 0) > 0, kind
    for rep in reports:
        other = 3 - rep["sysid"]
        assert rep["used"] == [other], rep  # every real neighbour heard, nothing else ever used
        assert rep["commands"] == []
        bus = rep["bus"]
        assert bus["rejected_unsigned"] > 0 and bus["rejected_unknown_sender"] > 0
        assert bus["rejected_replayed"] > 0 and bus["rejected_bad_signature"] + bus["rejected_rate_limited"] > 0


def test_the_same_attack_on_an_insecure_swarm_shows_the_damage(tmp_path):
    swarm = f"f{uuid.uuid4().hex[:8]}"
    agents = [start(swarm, s, 7.0, None) for s in (1, 2)]
    out = tmp_path / "attack.json"
    r = subprocess.run([sys.executable, "-m", "shiner_uav.bus.attack", "--swarm", swarm, "--duration", "4",
                        "--flood-rate", "500", "--out", str(out), "--wait", "10"],
                       capture_output=True, text=True, timeout=120, env=ENV)
    assert r.returncode == 0, r.stderr
    attack = json.loads(out.read_text())
    reports = [finish(a) for a in agents]
    for rep in reports:
        assert set(attack["phantom_sysids"]) & set(rep["used"]), rep["used"]  # phantoms were used
        assert "land" in rep["commands"] and "go" in rep["commands"]  # forged commands obeyed
