"""Zenoh over TLS with mutual authentication and the generated access control, on loopback.

Sessions: drone 1 listens; drone 2, the operator, a revoked drone 3 (its certificate is still
signed by the swarm CA but is no longer in the ACL) and two outsiders (no certificate; a
certificate of another CA) connect to it. What each may put arrives; nothing else does.
"""

from __future__ import annotations

import asyncio
import json
import socket
import time
import uuid
from pathlib import Path

import pytest

from shiner_uav.bus import open_bus
from shiner_uav.bus.base import BusError
from shiner_uav.bus.cells import CellGrid
from shiner_uav.bus.wire import WIRE_VERSION, FlightState, StateMessage, encode_state
from shiner_uav.bus.zenoh_bus import ZenohBus, load_zenoh_config
from shiner_uav.keys.keyring import Keyring
from shiner_uav.keys.zenoh_profiles import access_control, build_profile, ensure_certificates, write_profiles

TIMEOUT_S = 8.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def write(ring: Keyring, name: str, text: str) -> Path:
    path = ring.path / "zenoh" / f"{name}.json5"
    path.parent.mkdir(exist_ok=True)
    path.write_text(text)
    return path


async def wait_connected(buses, n: int) -> None:
    deadline = time.monotonic() + TIMEOUT_S
    while time.monotonic() < deadline:
        if all(len(b.connected_zids()) >= n for b in buses):
            return
        await asyncio.sleep(0.05)
    raise AssertionError([b.connected_zids() for b in buses])


def test_generated_acl_names_each_identity_and_its_keys(tmp_path):
    ring = Keyring.create(tmp_path / "k", "acl", [1, 2])
    acl = access_control("acl", ring.roster())
    assert acl["default_permission"] == "deny"
    subjects = {s["id"]: s["cert_common_names"] for s in acl["subjects"]}
    assert subjects == {"drone-1": ["shiner-acl-1"], "drone-2": ["shiner-acl-2"], "operator": ["shiner-acl-operator"]}
    rules = {r["id"]: r for r in acl["rules"]}
    assert rules["drone-2-puts"]["key_exprs"] == ["shiner/acl/state/2", "shiner/acl/status/2", "shiner/acl/ack/2",
                                                  "shiner/acl/cell/*/*/state/2"]
    assert rules["drone-2-puts"]["flows"] == ["ingress"]
    assert rules["operator-puts"]["key_exprs"] == ["shiner/acl/cmd/*"]
    paths = write_profiles(ring, multicast=False)
    assert len(paths) == 3
    for p in paths:  # every profile parses as a zenoh config, with its files resolved
        load_zenoh_config(p)
    ring.revoke(2)
    assert len(write_profiles(ring, multicast=False)) == 2
    assert not (ring.path / "zenoh" / "drone-2.json5").exists()
    assert "shiner-acl-2" not in (ring.path / "zenoh" / "drone-1.json5").read_text()
    with pytest.raises(Exception, match="only tls"):
        build_profile("acl", 1, ring.roster(), listen=["tcp/0.0.0.0:7447"])


def test_tls_mtls_and_acl_let_through_only_what_each_certificate_may_put(tmp_path):
    swarm = f"t{uuid.uuid4().hex[:8]}"
    ring = Keyring.create(tmp_path / "k", swarm, [1, 2, 3])
    ensure_certificates(ring, [1, 2, 3, "operator"])
    ring.revoke(3)  # 3 keeps a CA-signed certificate but leaves the ACL
    roster = ring.roster()
    other = Keyring.create(tmp_path / "other", swarm, [2])  # an outsider's own CA, same CN
    ensure_certificates(other, [2])
    port = free_port()
    listen = [f"tls/127.0.0.1:{port}"]
    connect = listen
    p1 = write(ring, "p1", build_profile(swarm, 1, roster, listen=listen, multicast=False))
    p2 = write(ring, "p2", build_profile(swarm, 2, roster, listen=[], connect=connect, multicast=False))
    pop = write(ring, "pop", build_profile(swarm, "operator", roster, listen=[], connect=connect, multicast=False))
    old_roster = roster.with_drone(3, roster.drones[3].public_key)  # 3's own (stale) profile
    p3 = write(ring, "p3", build_profile(swarm, 3, old_roster, listen=[], connect=connect, multicast=False))
    px = write(other, "px", build_profile(swarm, 2, other.roster(), listen=[], connect=connect, multicast=False))
    plain = tmp_path / "plain.json5"
    plain.write_text(json.dumps({"mode": "peer", "connect": {"endpoints": [f"tcp/127.0.0.1:{port}"]},
                                 "scouting": {"multicast": {"enabled": False}}}))

    async def main():
        got: list[tuple[str, bytes]] = []
        b1 = ZenohBus(swarm, 1, p1)
        b1.listen(f"shiner/{swarm}/**", lambda k, p: got.append((k, p)))
        b2 = ZenohBus(swarm, 2, p2)
        bop = ZenohBus(swarm, None, pop)
        b3 = ZenohBus(swarm, 3, p3)
        bx = ZenohBus(swarm, 2, px)
        bplain = ZenohBus(swarm, 2, plain)
        everyone = [b1, b2, bop, b3, bx, bplain]
        try:
            await wait_connected([b2, bop, b3], 1)
            await asyncio.sleep(0.3)
            assert bx.connected_zids() == [] and bplain.connected_zids() == []
            for k in range(20):  # repeated: a put lost while routes settle would not prove anything
                b2.put(f"shiner/{swarm}/state/2", b"2 own state")
                b2.put(f"shiner/{swarm}/status/2", b"2 own status")
                b2.put(f"shiner/{swarm}/state/1", b"2 as 1")
                b2.put(f"shiner/{swarm}/cell/{k - 10}/3/state/2", b"2 own state in a cell")
                b2.put(f"shiner/{swarm}/cell/0/{-k}/state/1", b"2 as 1 in a cell")
                b2.put(f"shiner/{swarm}/cell/0/0/status/2", b"2 off the scheme")
                bop.put(f"shiner/{swarm}/cell/0/0/state/2", b"operator as 2 in a cell")
                b2.put(f"shiner/{swarm}/cmd/land", b"2 commands")
                bop.put(f"shiner/{swarm}/cmd/go", b"operator go")
                bop.put(f"shiner/{swarm}/state/2", b"operator as 2")
                b3.put(f"shiner/{swarm}/state/3", b"revoked 3")
                bx.put(f"shiner/{swarm}/state/2", b"outsider CA")
                bplain.put(f"shiner/{swarm}/state/2", b"no tls")
                await asyncio.sleep(0.05)
            await asyncio.sleep(0.5)
        finally:
            for b in everyone:
                b.close()
        return got

    got = asyncio.run(main())
    heard = {p for _, p in got}
    assert heard == {b"2 own state", b"2 own status", b"operator go", b"2 own state in a cell"}, heard
    assert sum(p == b"2 own state" for _, p in got) >= 15
    assert len({k for k, p in got if p == b"2 own state in a cell"}) >= 15  # in many cells


@pytest.mark.parametrize("cells", [None, CellGrid(10.0, 10.0, margin_m=1.0)], ids=["all-to-all", "cells"])
def test_signed_states_over_tls_end_to_end(tmp_path, cells):
    swarm = f"t{uuid.uuid4().hex[:8]}"
    ring = Keyring.create(tmp_path / "k", swarm, [1, 2])
    ensure_certificates(ring, [1, 2, "operator"])
    port = free_port()
    p1 = write(ring, "p1", build_profile(swarm, 1, ring.roster(), listen=[f"tls/127.0.0.1:{port}"], multicast=False))
    p2 = write(ring, "p2", build_profile(swarm, 2, ring.roster(), listen=[], connect=[f"tls/127.0.0.1:{port}"],
                                         multicast=False))

    async def main():
        a = open_bus("zenoh", swarm, 1, config_path=p1, security=ring.bus_security(1), cells=cells)
        b = open_bus("zenoh", swarm, 2, config_path=p2, security=ring.bus_security(2), cells=cells)
        got = []
        a.subscribe(lambda k, p: got.append(k))
        a.set_position(0.0, 0.0)
        try:
            deadline = time.monotonic() + TIMEOUT_S
            seq = 0
            while len(got) < 10 and time.monotonic() < deadline:
                seq += 1
                east_m = -5.0 + (seq % 2) * 10.0  # across the border east = 0 and back
                b.set_position(1.0, east_m)
                b.publish(encode_state(StateMessage(WIRE_VERSION, 2, seq, time.time(), 1.0, east_m, -5.0, 0.0, 0.0,
                                                    0.0, None, FlightState.READY)))
                await asyncio.sleep(0.05)
        finally:
            a.close()
            b.close()
        return got, a.counters

    got, counters = asyncio.run(main())
    assert len(got) >= 10 and counters["verified"] >= 10, counters
    if cells is None:
        assert counters["rejected"] == 0, counters
    else:
        # the two cells are two subscriptions: on a loaded machine a state can arrive after the next
        # one (from the other cell) and is refused as a replay; nothing else may be refused
        assert counters["rejected"] == counters.get("rejected_replayed", 0) <= 2, counters
    if cells is not None:  # signed for, and heard on, both cells
        assert set(got) == {f"shiner/{swarm}/cell/0/-1/state/2", f"shiner/{swarm}/cell/0/0/state/2"}


def test_a_readable_tls_key_or_a_missing_file_is_refused_naming_it(tmp_path):
    ring = Keyring.create(tmp_path / "k", "acl", [1])
    (path,) = [p for p in write_profiles(ring, multicast=False) if p.endswith("drone-1.json5")]
    import os

    os.chmod(ring.secret_path("tls-shiner-acl-1.key"), 0o644)
    with pytest.raises(BusError, match="readable by group or others"):
        load_zenoh_config(path)
    (ring.path / "tls" / "ca.crt").unlink()
    with pytest.raises(BusError, match="root_ca_certificate: file not found"):
        load_zenoh_config(path)
