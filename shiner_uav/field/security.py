"""`shiner-uav field --secure`: a keyring per run, each agent with only its own bundle, MAVLink signed.

Made as an operator would with `shiner-uav keys` (the same keyring API, shiner_uav.keys):

- `keys init`: a keyring of the run's swarm in OUT/keys/swarm (a key pair per sysid, the operator
  key, the roster; secrets 0600);
- `keys mavlink`: a MAVLink 2 signing key per vehicle, sent to its (mock) autopilot with
  SETUP_SIGNING over its ground-station link before any agent starts, and confirmed by the
  vehicle's next signed HEARTBEAT (`provision_all`); the autopilot then refuses every unsigned
  packet but RADIO_STATUS;
- `keys export`: OUT/keys/drone-N for each agent (its own Ed25519 key, its MAVLink key, the
  roster) and OUT/keys/ground for the orchestrator's ground station (the operator key);
- with `tls`, `keys zenoh-config`: certificates from the swarm CA and a TLS + mTLS + ACL Zenoh
  profile per identity, each listening on its own loopback port and connecting to the ground
  station and the agents before it (a full mesh, no multicast), in each bundle.

Agents then run with `--keyring OUT/keys/drone-N --signing-key .../mavlink-N.key` (and
`--zenoh-config` its profile), the ground station signs its commands with the operator key
(shiner_uav.ground.session.operator_security), and the field's own GCS link signs too.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from shiner_uav.keys.keyring import Keyring, identity_name
from shiner_uav.keys.roster import OPERATOR


def free_tcp_ports(n: int) -> list[int]:
    """n distinct free TCP ports on 127.0.0.1 (the kernel's picks, held until all are chosen)."""
    import socket

    socks = []
    try:
        for _ in range(n):
            s = socket.socket()
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        return [int(s.getsockname()[1]) for s in socks]
    finally:
        for s in socks:
            s.close()


@dataclass
class RunSecurity:
    """The keys of one secure run (see the module docstring). Create with `RunSecurity.create`."""

    root: Path
    swarm: str
    sysids: list[int]
    tls: bool = False
    ports: dict[str, int] = field(default_factory=dict)  # identity name -> its TLS listen port
    provisioned: dict[int, str] = field(default_factory=dict)  # sysid -> what the vehicle's provisioning said

    @classmethod
    def create(cls, root: Path, swarm: str, sysids: list[int], tls: bool = False) -> RunSecurity:
        sec = cls(Path(root), swarm, list(sysids), tls)
        ring = Keyring.create(sec.root / "swarm", swarm, sec.sysids, operator=True)
        for sysid in sec.sysids:
            ring.mavlink_key(sysid, create=True)
        if tls:
            sec._tls_profiles(ring)
        for sysid in sec.sysids:
            ring.export_bundle(sysid, sec.bundle(sysid))
        ring.export_bundle(OPERATOR, sec.root / "ground")
        return sec

    def _tls_profiles(self, ring: Keyring) -> None:
        from shiner_uav.keys.zenoh_profiles import build_profile, ensure_certificates

        identities: list[int | str] = [OPERATOR, *self.sysids]  # the ground station first: it listens first
        ensure_certificates(ring, identities)
        ports = free_tcp_ports(len(identities))
        self.ports = {identity_name(i): p for i, p in zip(identities, ports)}
        roster = ring.roster()
        for n, identity in enumerate(identities):
            before = [f"tls/127.0.0.1:{p}" for p in ports[:n]]
            text = build_profile(self.swarm, identity, roster, listen=[f"tls/127.0.0.1:{ports[n]}"],
                                 connect=before, multicast=False)
            ring.write_public(f"zenoh/{identity_name(identity)}.json5", text.encode())

    # -- what each process is given ---------------------------------------------------------------
    @property
    def full(self) -> Keyring:
        return Keyring.open(self.root / "swarm")

    def bundle(self, sysid: int) -> Path:
        return self.root / f"drone-{sysid}"

    def agent_flags(self, sysid: int) -> list[str]:
        """The agent's bus and MAVLink security flags: its own bundle, its own MAVLink key."""
        d = self.bundle(sysid)
        argv = ["--keyring", str(d), "--signing-key", str(d / "secrets" / f"mavlink-{sysid}.key")]
        if self.tls:
            argv += ["--zenoh-config", str(d / "zenoh" / f"{identity_name(sysid)}.json5")]
        return argv

    def ground_security(self) -> Any:
        """The ground station's BusSecurity: the operator key of the ground bundle, as `shiner-uav swarm`."""
        from shiner_uav.ground.session import operator_security

        return operator_security(Keyring.open(self.root / "ground"))

    def ground_zenoh_config(self) -> str | None:
        return str(self.root / "ground" / "zenoh" / "operator.json5") if self.tls else None

    def mavlink_key(self, sysid: int) -> bytes:
        """Vehicle `sysid`'s MAVLink signing key (the operator's full keyring holds every one)."""
        return self.full.mavlink_key(sysid)

    # -- provisioning ---------------------------------------------------------------------------------
    def provision_all(self, connect_of: Any, timeout_s: float = 10.0, workers: int = 8) -> tuple[bool, str]:
        """SETUP_SIGNING to every vehicle over `connect_of(sysid)` (its GCS link), in parallel;
        (all confirmed, one line saying what happened)."""
        import os

        os.environ.setdefault("MAVLINK20", "1")  # SETUP_SIGNING is a MAVLink 2 message
        from shiner_uav.keys.mavlink_signing import ProvisioningError, provision

        def one(sysid: int) -> tuple[int, bool, str]:
            try:
                result = provision(connect_of(sysid), sysid, self.mavlink_key(sysid), timeout_s=timeout_s)
            except ProvisioningError as exc:
                return sysid, False, str(exc)
            return sysid, result.confirmed, result.detail

        t0 = time.monotonic()
        with ThreadPoolExecutor(max_workers=max(1, min(workers, len(self.sysids)))) as pool:
            results = list(pool.map(one, self.sysids))
        self.provisioned = {s: ("confirmed: " if ok else "NOT confirmed: ") + why for s, ok, why in results}
        bad = [(s, why) for s, ok, why in results if not ok]
        took = time.monotonic() - t0
        if bad:
            return False, f"{len(bad)} of {len(results)} vehicles not provisioned ({took:.1f} s): " + "; ".join(
                f"sysid {s}: {why}" for s, why in bad[:3])
        return True, f"{len(results)} vehicles provisioned over SETUP_SIGNING and signing ({took:.1f} s)"

    def summary(self) -> dict[str, Any]:
        return {"secure": True, "keyring": str(self.root / "swarm"), "bundles": str(self.root),
                "zenoh": "TLS + mTLS + ACL" if self.tls else "plain TCP (messages signed end to end)",
                "mavlink_signing": {str(k): v for k, v in sorted(self.provisioned.items())}}
