"""`shiner-uav agent` command line: a bad flag or config is one line naming it, exit 2."""

from __future__ import annotations

import subprocess
import sys

import pytest

from shiner_uav.config import config_dir

BASE = ["--sysid", "3", "--connect", "udpout:127.0.0.1:17990", "--steps", "3", "--insecure"]


def _agent(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "shiner_uav.cli", "agent", *args], capture_output=True,
                          text=True, timeout=30)


@pytest.mark.parametrize("args,needle", [
    (["--sysid", "0", "--connect", "udpout:127.0.0.1:17990", "--steps", "3"], "--sysid"),
    (["--sysid", "x", "--connect", "udpout:127.0.0.1:17990", "--steps", "3"], "--sysid"),
    (["--sysid", "3", "--connect", "carrier-pigeon", "--steps", "3"], "--connect"),
    (["--sysid", "3", "--connect", "udpout:127.0.0.1:99999", "--steps", "3"], "--connect"),
    ([*BASE, "--go", "later"], "--go"),
    ([*BASE, "--fault-bus-rx-loss", "1.5"], "--fault-bus-rx-loss"),
    ([*BASE, "--fault-clock-offset-s", "nan"], "--fault-clock-offset-s"),
    ([*BASE, "--backend", "mavsdk", "--signing-key", "/nonexistent/key"], "mavsdk backend cannot sign"),
    ([*BASE, "--signing-key", "/nonexistent/key"], "--signing-key /nonexistent/key: cannot read"),
    ([*BASE, "--duration", "5"], "--duration"),
    ([*BASE, "--log-format", "xml"], "--log-format"),
    ([*BASE, "--backend", "dronekit"], "--backend"),
    ([*BASE, "--wait-swarm", "0"], "--wait-swarm"),
    ([*BASE, "--swarm", "a/b"], "--swarm"),
    ([*BASE, "--zenoh-config", "/nonexistent/zenoh.json5"], "--zenoh-config"),
    ([*BASE, "--config", "/nonexistent/agent.toml"], "not found"),
    (["--sysid", "3", "--connect", "udpout:127.0.0.1:17990", "--steps", "-2"], "--steps"),
])
def test_bad_flag_is_one_line_naming_it(args, needle):
    res = _agent(*args)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], res.stderr
    assert "Traceback" not in res.stderr


@pytest.mark.parametrize("text,needle", [
    ("[reference]\nlat_deg = 1.0\nlon_deg = 2.0\n", "rule"),
    ("[reference]\nlat_deg = 1.0\nlon_deg = 2.0\n[rule]\nc1 = 0.1\nc2_m = 1\nradius_m = 1\nweight = 1\n"
     "spacing_m = 1\n[fence]\nkind = 'square'\n", "kind"),
    ("this is = not toml [", "malformed TOML"),
    ("[reference]\nlat_deg = 1.0\nlon_deg = 2.0\n[rule]\nc1 = 0.1\nc2_m = 1\nradius_m = 1\nweight = 1\n"
     "spacing_m = 1\n[setpoint]\nresend_hz = 1\n", "resend_hz"),
])
def test_bad_config_is_one_line_naming_the_key(tmp_path, text, needle):
    path = tmp_path / "agent.toml"
    path.write_text(text)
    res = _agent(*BASE, "--config", str(path))
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and str(path) in lines[0], res.stderr


def test_systemd_unit_template_runs_the_agent_per_sysid():
    from shiner_uav.config import config_dir

    text = (config_dir() / "systemd" / "shiner-uav-agent@.service").read_text()
    assert "--sysid %i" in text and "shiner-uav agent" in text.replace("/opt/shiner-uav/venv/bin/", "")
    assert "Restart=on-failure" in text and "StandardOutput=journal" in text
    assert "RestartPreventExitStatus=2 3 4 5 6 130" in text  # never take off again after a failsafe landing
    assert "--log-format json" in text
    # it never takes off without the operator's go: `--go operator` comes last, after $SHINER_EXTRA
    lines = text[text.index("ExecStart="):].splitlines()
    end = next(i for i, line in enumerate(lines) if not line.rstrip().endswith("\\"))
    exec_start = " ".join(line.rstrip(" \\").strip() for line in lines[:end + 1])
    assert exec_start.endswith("$SHINER_EXTRA --go operator") and "--go now" not in exec_start
    # and on a signed bus: without its keyring bundle it refuses to start (never unsigned by accident)
    assert "--keyring ${SHINER_KEYRING}" in exec_start and "--insecure" not in exec_start


def test_help_documents_every_exit_status_and_hides_the_fault_flags():
    res = _agent("--help")
    assert res.returncode == 0
    for code in ("0 end action", "1 could not", "2 bad flag", "3 a pilot", "4 a failsafe", "5 autopilot",
                 "6 refused by a hard limit", "130 a second signal"):
        assert code in " ".join(res.stdout.split()), code
    assert "--go {operator,now}" in res.stdout and "--signing-key" in res.stdout
    assert "--fault" not in res.stdout


def test_mavsdk_backend_refuses_a_signing_key_from_the_config(tmp_path):
    key = tmp_path / "mavlink.key"
    key.write_text("00" * 32)
    text = (config_dir() / "agent.toml").read_text().replace('signing_key = ""', f'signing_key = "{key}"')
    cfg = tmp_path / "agent.toml"
    cfg.write_text(text)
    res = _agent(*BASE, "--config", str(cfg), "--backend", "mavsdk")
    assert res.returncode == 2
    assert res.stderr.strip() == ("shiner-uav agent: error: [link] signing_key: the mavsdk backend cannot sign "
                                  "MAVLink; use --backend pymavlink")
