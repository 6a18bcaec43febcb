"""`field --secure`: the run's keyring and bundles, and MAVLink signing provisioned on a real mock-vehicle."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
import time
import uuid
from pathlib import Path

from shiner_uav.field.gcs import command_land
from shiner_uav.field.runfiles import free_port_block
from shiner_uav.field.security import RunSecurity
from shiner_uav.keys.keyring import Keyring


def test_each_agent_gets_only_its_own_bundle_and_the_ground_the_operator_key(tmp_path: Path) -> None:
    sec = RunSecurity.create(tmp_path / "keys", "sec", [1, 2, 3])
    for sysid in (1, 2, 3):
        d = sec.bundle(sysid)
        assert sorted(p.name for p in (d / "secrets").iterdir()) == [f"drone-{sysid}.key", f"mavlink-{sysid}.key"]
        for p in (d / "secrets").iterdir():
            assert stat.S_IMODE(os.stat(p).st_mode) == 0o600
        ring = Keyring.open(d)
        assert ring.kind == "drone" and ring.sysid == sysid and sorted(ring.roster().drones) == [1, 2, 3]
        flags = sec.agent_flags(sysid)
        assert flags[flags.index("--keyring") + 1] == str(d)
        assert Path(flags[flags.index("--signing-key") + 1]).read_text().strip() == sec.mavlink_key(sysid).hex()
        assert "--zenoh-config" not in flags
    assert sorted(p.name for p in (tmp_path / "keys" / "ground" / "secrets").iterdir()) == ["operator.key"]
    assert sec.ground_security().secure and sec.ground_zenoh_config() is None
    assert len({sec.mavlink_key(i) for i in (1, 2, 3)}) == 3  # a key per vehicle


def test_tls_profiles_give_each_identity_its_own_port_and_the_ones_before_it(tmp_path: Path) -> None:
    sec = RunSecurity.create(tmp_path / "keys", "sect", [1, 2], tls=True)
    ports = sec.ports
    assert sorted(ports) == ["drone-1", "drone-2", "operator"] and len(set(ports.values())) == 3
    text = (sec.bundle(2) / "zenoh" / "drone-2.json5").read_text()
    assert f"tls/127.0.0.1:{ports['drone-2']}" in text
    assert f"tls/127.0.0.1:{ports['operator']}" in text and f"tls/127.0.0.1:{ports['drone-1']}" in text
    flags = sec.agent_flags(2)
    assert flags[flags.index("--zenoh-config") + 1].endswith("drone-2/zenoh/drone-2.json5")
    assert sec.ground_zenoh_config().endswith("ground/zenoh/operator.json5")


def test_signing_is_provisioned_and_then_only_signed_commands_are_answered(tmp_path: Path) -> None:
    base = free_port_block(4)
    mock = subprocess.Popen(
        [sys.executable, "-m", "mock_vehicle", "--sysid", "1", "--count", "2",
         "--mavlink", f"udpin:127.0.0.1:{base}", "--mavlink", f"udpin:127.0.0.1:{base + 2}",
         "--param", "MOCK_BOOT_SCALE=0.05", "--events", str(tmp_path / "events.jsonl")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert mock.stdout is not None
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and "ready" not in mock.stdout.readline():
            pass
        sec = RunSecurity.create(tmp_path / "keys", f"s{uuid.uuid4().hex[:6]}", [1, 2])

        def gcs(sysid: int) -> str:
            return f"udpout:127.0.0.1:{base + 2 + sysid - 1}"

        ok, detail = sec.provision_all(gcs, timeout_s=10.0)
        assert ok, detail
        assert sorted(sec.provisioned) == [1, 2] and all(v.startswith("confirmed") for v in sec.provisioned.values())
        assert not command_land(gcs(1), 1, timeout_s=2.0)  # unsigned: refused without an answer
        assert not command_land(gcs(1), 1, timeout_s=2.0, signing_key=sec.mavlink_key(2))  # another's key
        assert command_land(gcs(1), 1, timeout_s=5.0, signing_key=sec.mavlink_key(1))
    finally:
        mock.terminate()
        _, err = mock.communicate(timeout=10)
    counters = err.strip().splitlines()[-1]
    assert "'unsigned'" in counters and "'bad_signature'" in counters, counters
