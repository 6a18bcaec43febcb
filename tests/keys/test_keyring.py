"""The keyring: 0600 secrets, refusal of readable keys, roster edits, bundles, the keys CLI."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys

import pytest

from shiner_uav.cli import main
from shiner_uav.keys.keyring import Keyring, KeyringError
from shiner_uav.keys.roster import parse_sysids


def mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_init_makes_a_key_pair_per_sysid_an_operator_and_a_roster(tmp_path):
    ring = Keyring.create(tmp_path / "k", "alpha", [1, 2, 3])
    roster = ring.roster()
    assert sorted(roster.drones) == [1, 2, 3] and roster.operator is not None
    assert len({e.public_key for e in roster.drones.values()} | {roster.operator.public_key}) == 4
    for name in ("drone-1.key", "drone-2.key", "drone-3.key", "operator.key"):
        assert mode(ring.secret_path(name)) == 0o600
    assert mode(ring.path / "secrets") == 0o700 and mode(ring.path) == 0o700
    assert ring.secret_key(2) is not None and ring.secret_key("operator") is not None


@pytest.mark.parametrize("bad_mode", [0o644, 0o640, 0o604, 0o660])
def test_a_group_or_world_readable_secret_is_refused(tmp_path, bad_mode):
    ring = Keyring.create(tmp_path / "k", "alpha", [1])
    os.chmod(ring.secret_path("drone-1.key"), bad_mode)
    with pytest.raises(KeyringError, match=r"readable by group or others .*chmod 600"):
        ring.secret_key(1)
    with pytest.raises(KeyringError):
        ring.bus_security(1)


def test_a_secret_that_does_not_match_the_roster_is_refused(tmp_path):
    a = Keyring.create(tmp_path / "a", "alpha", [1])
    b = Keyring.create(tmp_path / "b", "alpha", [1])
    b.write_secret("drone-1.key", a.read_secret("drone-1.key"))
    with pytest.raises(KeyringError, match="does not match the roster"):
        b.secret_key(1)


def test_add_revoke_and_replace(tmp_path):
    ring = Keyring.create(tmp_path / "k", "alpha", [1, 2])
    with pytest.raises(KeyringError, match="already in the roster"):
        ring.add(2)
    old = ring.roster().drones[2].public_key
    assert ring.add(2, replace=True) != old
    ring.add(7)
    ring.revoke(1)
    roster = ring.roster()
    assert roster.drones[1].revoked and not ring.has_secret(1)
    assert roster.active_key(1) is None and roster.active_key(7) is not None
    ring.add(1)  # a revoked sysid can be given a new key
    assert not ring.roster().drones[1].revoked
    with pytest.raises(KeyringError, match="not in the roster"):
        ring.revoke(9)
    ring.add(9, public_key=b"\x01" * 32)
    assert not ring.has_secret(9)


def test_a_drone_bundle_has_only_its_own_secrets(tmp_path):
    ring = Keyring.create(tmp_path / "k", "alpha", [1, 2, 3])
    ring.mavlink_key(2, create=True)
    bundle = ring.export_bundle(2, tmp_path / "drone-2")
    secrets = sorted(p.name for p in (bundle.path / "secrets").iterdir())
    assert secrets == ["drone-2.key", "mavlink-2.key"]
    assert all(mode(p) == 0o600 for p in (bundle.path / "secrets").iterdir())
    reopened = Keyring.open(bundle.path)
    assert (reopened.kind, reopened.sysid) == ("drone", 2)
    assert reopened.roster() == ring.roster()
    sec = reopened.bus_security(2)
    assert sec.secure and sec.signer.identity == 2
    with pytest.raises(KeyringError, match="not found"):
        reopened.secret_key(1)
    with pytest.raises(KeyringError, match="drone bundle"):
        reopened.add(5)
    ground = ring.export_bundle("operator", tmp_path / "ground")
    assert sorted(p.name for p in (ground.path / "secrets").iterdir()) == ["operator.key"]


def test_signing_stamps_are_persisted_in_the_keyring(tmp_path):
    ring = Keyring.create(tmp_path / "k", "alpha", [1])
    sec = ring.bus_security(1)
    stamp = sec.signer.next_stamp()
    assert int((ring.path / "state" / "drone-1.stamp").read_text()) == stamp
    assert mode(ring.path / "state" / "drone-1.stamp") == 0o600
    assert ring.stamp_floor_us(1) > stamp


def test_mavlink_key_is_32_bytes_0600_and_stable(tmp_path):
    ring = Keyring.create(tmp_path / "k", "alpha", [4])
    key = ring.mavlink_key(4, create=True)
    assert len(key) == 32 and ring.mavlink_key(4) == key
    assert mode(ring.secret_path("mavlink-4.key")) == 0o600
    # the agent link's loader reads the same file (64 hex digits)
    from shiner_uav.link.pymavlink_link import load_signing_key

    assert load_signing_key(ring.secret_path("mavlink-4.key")) == key


def test_opening_something_that_is_not_a_keyring_is_one_clear_error(tmp_path):
    with pytest.raises(KeyringError, match="not a keyring"):
        Keyring.open(tmp_path)
    (tmp_path / "keyring.toml").write_text("format = [")
    with pytest.raises(KeyringError, match="malformed TOML"):
        Keyring.open(tmp_path)
    ring = Keyring.create(tmp_path / "k", "alpha", [1])
    (ring.path / "roster.toml").write_text('format = 1\nswarm = "alpha"\n[drones.1]\npublic_key = "abc"\n')
    with pytest.raises(KeyringError, match=r"drones.1.*not base64|public_key"):
        ring.roster()
    with pytest.raises(KeyringError, match="already a keyring"):
        Keyring.create(ring.path, "alpha", [1])


def test_parse_sysids():
    assert parse_sysids("1-3,7,5-5") == [1, 2, 3, 5, 7]
    for bad in ("0-3", "1-256", "3-1", "a", "1-", ""):
        with pytest.raises(ValueError):
            parse_sysids(bad)


def test_cli_init_show_add_revoke_export(tmp_path, capsys):
    out = tmp_path / "ring"
    assert main(["keys", "init", "--swarm", "beta", "--sysids", "1-3", "--out", str(out)]) == 0
    assert main(["keys", "show", "--dir", str(out), "--json"]) == 0
    shown = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert [r["identity"] for r in shown["identities"]] == [1, 2, 3, "operator"]
    assert all(r["secret_here"] and not r["revoked"] for r in shown["identities"])
    assert main(["keys", "revoke", "--dir", str(out), "--sysid", "3"]) == 0
    assert main(["keys", "add", "--dir", str(out), "--sysid", "4"]) == 0
    assert main(["keys", "export", "--dir", str(out), "--sysid", "4", "--out", str(tmp_path / "b4")]) == 0
    os.chmod(out / "secrets" / "drone-1.key", 0o644)
    assert main(["keys", "show", "--dir", str(out)]) == 0
    assert "PROBLEM" in capsys.readouterr().out


def test_cli_errors_are_one_line_without_traceback(tmp_path):
    ring = Keyring.create(tmp_path / "k", "alpha", [1])
    os.chmod(ring.secret_path("drone-1.key"), 0o644)
    cases = [
        ["keys", "export", "--dir", str(ring.path), "--sysid", "1", "--out", str(tmp_path / "x")],
        ["keys", "init", "--swarm", "a/b", "--sysids", "1", "--out", str(tmp_path / "y")],
        ["keys", "init", "--swarm", "a", "--sysids", "1-999", "--out", str(tmp_path / "y")],
        ["keys", "show", "--dir", str(tmp_path / "nothing")],
        ["keys", "add", "--dir", str(ring.path), "--sysid", "300"],
    ]
    for argv in cases:
        r = subprocess.run([sys.executable, "-m", "shiner_uav.cli", *argv], capture_output=True, text=True,
                           timeout=60)
        assert r.returncode == 2, (argv, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr, r.stderr
