"""`shiner-uav swarm` and `shiner-uav preflight` command lines: bad flags and keyrings are one line naming
them (exit 2); with nobody on the bus a command names the problem and fails (exit 1)."""

from __future__ import annotations

import json
import uuid

import pytest

from shiner_uav.keys.keyring import Keyring

from .procs import run_cli


def _error(res, *needles):
    assert res.returncode == 2, (res.returncode, res.stdout, res.stderr)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    for n in needles:
        assert n in lines[0], lines[0]


@pytest.fixture(scope="module")
def ring(tmp_path_factory):
    root = tmp_path_factory.mktemp("keys")
    full = Keyring.create(root / "full", "alpha", [1, 2, 3])
    return {"full": full.path, "drone-3": full.export_bundle(3, root / "drone-3").path}


@pytest.mark.parametrize("args,needles", [
    (["swarm", "go", "--swarm", "x"], ["no bus security chosen", "--keyring DIR", "--insecure"]),
    (["swarm", "land", "--insecure", "--sysids", "3-1"], ["--sysids", "low to high"]),
    (["swarm", "land", "--insecure", "--timeout", "0"], ["--timeout must be > 0"]),
    (["swarm", "go", "--insecure", "--reference", "47.1,8.5"], ["--reference 47.1,8.5", "LAT,LON,ALT"]),
    (["swarm", "go", "--insecure", "--reference", "95,8.5,400"], ["--reference", "lat_deg"]),
    (["swarm", "hold", "--insecure", "--swarm", "a/b"], ["--swarm", "must not contain /"]),
    (["swarm", "hold", "--insecure", "--zenoh-config", "/nonexistent.json5"], ["--zenoh-config", "not found"]),
    (["swarm", "status", "--insecure", "--hz", "-1"], ["--hz must be > 0"]),
    (["swarm", "hold", "--keyring", "/nonexistent/keys"], ["--keyring", "not a keyring"]),
    (["swarm", "dance", "--insecure"], ["invalid choice: 'dance'"]),
    (["preflight", "--sysid", "0", "--connect", "udpout:127.0.0.1:18999"], ["--sysid must be 1-255"]),
    (["preflight", "--sysid", "3", "--connect", "pigeon"], ["--connect"]),
    (["preflight", "--sysid", "3", "--connect", "udpout:127.0.0.1:18999", "--measure", "0"], ["--measure must be > 0"]),
    (["preflight", "--sysid", "3", "--connect", "udpout:127.0.0.1:18999", "--reference", "1,2"], ["--reference 1,2"]),
    (["preflight", "--sysid", "3", "--connect", "udpout:127.0.0.1:18999", "--swarm", "s"],
     ["--swarm: give --keyring DIR", "--insecure"]),
    (["preflight", "--sysid", "3", "--connect", "udpout:127.0.0.1:18999", "--signing-key", "/nonexistent/k"],
     ["--signing-key /nonexistent/k: cannot read"]),
])
def test_bad_flags_are_one_line_naming_them(args, needles):
    _error(run_cli(*args, timeout_s=30), *needles)


def test_a_drone_bundle_cannot_send_swarm_commands(ring):
    _error(run_cli("swarm", "land", "--keyring", str(ring["drone-3"]), timeout_s=30),
           "bundle of sysid 3, not of operator")


def test_with_nobody_on_the_bus_a_command_fails_naming_why_and_status_says_nobody_is_heard():
    swarm = f"nobody-{uuid.uuid4().hex[:8]}"
    res = run_cli("swarm", "land", "--insecure", "--swarm", swarm, "--listen", "0.5", timeout_s=60)
    assert res.returncode == 1 and "no vehicle to command" in res.stderr and "give --sysids" in res.stderr
    res = run_cli("swarm", "land", "--insecure", "--swarm", swarm, "--sysids", "4-5", "--timeout", "1", "--json",
                  timeout_s=60)
    out = json.loads(res.stdout)
    assert res.returncode == 1 and out["silent"] == [4, 5] and out["targets"] == [4, 5] and out["sends"] >= 2
    assert "INSECURE" in res.stderr  # said loudly
    res = run_cli("swarm", "status", "--insecure", "--swarm", swarm, "--once", "--json", "--sysids", "7",
                  "--timeout", "1", timeout_s=60)
    out = json.loads(res.stdout)
    assert res.returncode == 1 and out["missing"] == [7] and out["vehicles"][0]["state"] == "missing"


def test_preflight_without_a_vehicle_fails_every_vehicle_item_and_exits_1(tmp_path):
    res = run_cli("preflight", "--sysid", "3", "--connect", "udpout:127.0.0.1:18998", "--wait", "1", "--json",
                  timeout_s=60)
    out = json.loads(res.stdout)
    assert res.returncode == 1 and not out["ok"]
    checks = {c["name"]: c["verdict"] for c in out["checks"]}
    assert checks["heartbeat"] == "FAIL" and checks["sysid"] == "FAIL" and checks["ceiling"] == "PASS"
    assert out["verdict"].startswith("18 checks:") and "NOT READY" in out["verdict"]
