"""`shiner-uav field --scenario attack --secure` end to end: the operator's go, hold, resume and land,
signed on MAVLink and Zenoh, with the hostile process beside the swarm (issues 9 and 10).

Real processes: mock-vehicle (SETUP_SIGNING, refusing unsigned packets), four `shiner-uav agent`s each
with only its own keyring bundle and MAVLink key, the orchestrator's ground station signing with the
operator key, and `python -m shiner_uav.bus.attack` with no key. The swarm must fly as if the attacker
were not there, and obey its operator."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import psutil

from .suite_load import LOAD_BOUND, failed_checks


def test_attack_secure_the_swarm_obeys_its_operator_and_ignores_the_attacker(tmp_path: Path) -> None:
    out = tmp_path / "attack"
    before = {p.pid for p in psutil.Process().children(recursive=True)}
    proc = subprocess.run(
        [sys.executable, "-m", "shiner_uav.cli", "field", "--scenario", "attack", "--secure", "--out", str(out),
         "--json"], capture_output=True, text=True, timeout=240)
    assert proc.returncode in (0, 1), proc.stderr[-3000:]
    s = json.loads(proc.stdout)
    v = s["verdict"]
    failed = failed_checks(s)  # every check must pass but deadlines (suite_load.py)
    assert failed <= LOAD_BOUND, {k: c["detail"] for k, c in v.items() if not c["ok"]}
    assert proc.returncode == (1 if failed else 0)
    # the operator's path: go, hold, resume, land, each accepted by all four, with its send time and delays
    assert [c["kind"] for c in s["commands"]] == ["go", "hold", "resume", "land"]
    for c in s["commands"]:
        assert c["accepted"] == [1, 2, 3, 4] and c["sends"] >= 1 and c["sent_s"] > 0
        assert all(0 <= a["after_s"] < 10 and a["phase"] for a in c["acks"].values())
    go = s["commands"][0]
    assert go["reference"] == [40.1164, -88.2434, 222.0]
    assert v["held"]["value"] <= 2.0  # every vehicle stopped within 2 s of the hold (ground truth)
    assert all(a["steps"] >= 20 and a["exit_code"] == 0 for a in s["agents"].values())
    # signed: each agent with its own bundle, every vehicle's MAVLink key provisioned and used
    assert s["security"]["secure"] and len(s["security"]["mavlink_signing"]) == 4
    assert all(x.startswith("confirmed") for x in s["security"]["mavlink_signing"].values())
    log = (out / "agents" / "3" / "agent.log").read_text()
    assert f"keyring {out / 'keys' / 'drone-3'}" in log
    # the attack happened, and nothing of it was used
    a = s["attack"]
    assert a["secure"] and a["sent_total"] > 1000 and a["flood_rate_achieved_per_s"] > 100
    assert a["phantom_sysids"] and a["impersonated_sysids"] == [1, 2, 3, 4]
    rej = a["rejections"]["total"]
    assert rej.get("signature: unsigned", 0) > 0 and rej.get("signature: bad_signature", 0) > 0, rej
    assert a["neighbour_states"]["foreign_offered"] == 0 and a["commands"]["acks_to_forged"] == 0
    report = (out / "report.md").read_text()
    for heading in ("## Operator commands", "## Security", "## Attack"):
        assert heading in report
    assert "as if the attacker were not there" in report
    assert {p.pid for p in psutil.Process().children(recursive=True)} - before == set()
