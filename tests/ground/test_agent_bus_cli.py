"""`shiner-uav agent` bus security on the command line: --keyring (signed) or --insecure; with neither
an operated agent refuses to start (one line naming both), a bench run (--go now) runs unsigned and
says so first; a wrong, foreign or too-open keyring is one line naming it."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from shiner_uav.keys.keyring import Keyring

BASE = ["--sysid", "3", "--connect", "udpout:127.0.0.1:17991", "--steps", "3"]


def _agent(*args: str, timeout: float = 30) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "shiner_uav.cli", "agent", *args], capture_output=True,
                          text=True, timeout=timeout)


def _one_line_error(res: subprocess.CompletedProcess, *needles: str) -> str:
    assert res.returncode == 2, (res.returncode, res.stderr)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


@pytest.fixture(scope="module")
def keyrings(tmp_path_factory):
    root = tmp_path_factory.mktemp("keys")
    full = Keyring.create(root / "full", "alpha", [1, 2, 3, 4])
    bundle4 = full.export_bundle(4, root / "drone-4")
    bundle3 = full.export_bundle(3, root / "drone-3")
    return {"full": full.path, "drone-3": bundle3.path, "drone-4": bundle4.path}


def test_an_operated_agent_without_keyring_or_insecure_refuses_naming_both():
    line = _one_line_error(_agent(*BASE), "no bus security chosen", "--keyring DIR", "--insecure")
    assert line.startswith("shiner-uav agent: error:")


def test_keyring_and_insecure_together_are_refused(keyrings):
    _one_line_error(_agent(*BASE, "--keyring", str(keyrings["drone-3"]), "--insecure"), "--insecure",
                    "not allowed with")


@pytest.mark.parametrize("which,extra,needles", [
    ("missing", [], ["--keyring", "not a keyring"]),
    ("drone-4", [], ["bundle of sysid 4", "not of drone-3"]),
    ("drone-3", ["--swarm", "beta"], ["--swarm beta", "for swarm 'alpha'"]),
])
def test_a_wrong_keyring_is_one_line_naming_it(keyrings, tmp_path, which, extra, needles):
    path = keyrings.get(which, tmp_path / "nowhere")
    _one_line_error(_agent(*BASE, "--keyring", str(path), *extra), *needles)


def test_a_secret_readable_by_others_is_refused_naming_the_chmod(keyrings, tmp_path):
    import shutil

    copy = tmp_path / "drone-3"
    shutil.copytree(keyrings["drone-3"], copy)
    secret = copy / "secrets" / "drone-3.key"
    os.chmod(secret, 0o644)
    _one_line_error(_agent(*BASE, "--keyring", str(copy)), "readable by group or others", f"chmod 600 {secret}")


def _first_event(*args: str) -> dict:
    proc = subprocess.Popen([sys.executable, "-m", "shiner_uav.cli", "agent", *args, "--log-format", "json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline() if proc.stdout else ""
    finally:
        proc.kill()
        proc.communicate(timeout=20)
    return json.loads(line)


def test_a_bench_run_with_go_now_and_no_keyring_runs_unsigned_and_says_so_first():
    ev = _first_event(*BASE, "--go", "now", "--swarm", "bench-t")
    assert ev["event"] == "security" and ev["secure"] is False
    assert ev["message"].startswith("INSECURE bus (--go now without --keyring)")


def test_with_its_bundle_the_agent_signs_and_names_its_identity_and_the_keyring_swarm(keyrings):
    ev = _first_event(*BASE, "--keyring", str(keyrings["drone-3"]))
    assert ev["event"] == "security" and ev["secure"] is True
    assert ev["message"].startswith(f"signed bus as drone-3 (keyring {keyrings['drone-3']}, swarm alpha, "
                                    "roster of 4 drones + operator)")
