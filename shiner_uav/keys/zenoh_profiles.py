"""Zenoh profiles with TLS, mutual authentication and access control, one per identity.

Each drone (and the ground station) gets a peer-mode profile whose only link protocol is
TLS with client certificates (`enable_mtls`): a host without a certificate from the swarm
CA cannot even open a session. Then Zenoh's access control (zenoh 1.x schema: ``rules``,
``subjects`` matched by ``cert_common_names``, ``policies``; zenoh-config's AclConfig,
checked against eclipse-zenoh/zenoh commons/zenoh-config/src/lib.rs and
zenoh.io/docs/manual/access-control) enforces on every peer, with `default_permission`
deny:

- ``shiner/<swarm>/**`` subscriptions may be declared by and to every roster identity;
- a put *arriving* (ingress) on ``state/N``, ``status/N``, ``ack/N`` and on N's state in any
  cell, ``cell/*/*/state/N`` (keyexpr.own_key_exprs), is allowed only from the certificate
  ``shiner-<swarm>-N``, on ``cmd/*`` only from ``shiner-<swarm>-operator``;
- puts *leaving* (egress) on ``shiner/<swarm>/**`` may go to any roster identity (in peer
  mode a peer sends only its own publications; it does not route others').

A revoked identity is left out of the subjects, so its certificate (still signed by the
CA) can put nothing: regenerate and redistribute the profiles after `keys revoke`.
File paths in a profile are relative to the profile's own directory and resolved by
`shiner_uav.bus.zenoh_bus.load_zenoh_config`, so a keyring bundle can be moved as a whole.
Decided: `verify_name_on_connect` is off (drones' addresses change; identity is the
certificate's CN checked by the ACL, the chain is checked against the swarm CA).
"""

from __future__ import annotations

import json
from typing import Sequence

from shiner_uav.bus.keyexpr import CMD, channel_wildcard, own_key_exprs, swarm_wildcard
from shiner_uav.keys import certs
from shiner_uav.keys.keyring import Keyring, KeyringError, identity_name
from shiner_uav.keys.roster import OPERATOR, Roster

DEFAULT_LISTEN = "tls/0.0.0.0:7447"


def _subject_id(identity: int | str) -> str:
    return identity_name(identity)


def access_control(swarm: str, roster: Roster) -> dict:
    """The `access_control` section for `swarm`'s active roster identities."""
    active: list[int | str] = [s for s, e in sorted(roster.drones.items()) if not e.revoked]
    if roster.operator is not None and not roster.operator.revoked:
        active.append(OPERATOR)
    if not active:
        raise KeyringError("no active identity in the roster: nothing to allow")
    rules: list[dict] = [
        {"id": "swarm-subscriptions", "permission": "allow", "flows": ["ingress", "egress"],
         "messages": ["declare_subscriber"], "key_exprs": [swarm_wildcard(swarm)]},
        {"id": "swarm-delivery", "permission": "allow", "flows": ["egress"],
         "messages": ["put"], "key_exprs": [swarm_wildcard(swarm)]},
    ]
    subjects: list[dict] = []
    policies: list[dict] = [
        {"id": "everyone-subscribes-and-receives", "rules": ["swarm-subscriptions", "swarm-delivery"],
         "subjects": [_subject_id(i) for i in active]},
    ]
    for identity in active:
        sid = _subject_id(identity)
        subjects.append({"id": sid, "cert_common_names": [certs.common_name(swarm, identity)]})
        if identity == OPERATOR:
            keys = [channel_wildcard(swarm, CMD)]
        else:
            keys = list(own_key_exprs(swarm, identity))  # type: ignore[arg-type]
        rule_id = f"{sid}-puts"
        rules.append({"id": rule_id, "permission": "allow", "flows": ["ingress"], "messages": ["put"],
                      "key_exprs": keys})
        policies.append({"id": f"{sid}-puts-its-own", "rules": [rule_id], "subjects": [sid]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def build_profile(
    swarm: str,
    identity: int | str,
    roster: Roster,
    *,
    listen: Sequence[str] = (DEFAULT_LISTEN,),
    connect: Sequence[str] = (),
    multicast: bool = True,
) -> str:
    """The JSON5 text of `identity`'s profile (paths relative to the keyring's zenoh/ dir)."""
    cn = certs.common_name(swarm, identity)
    for endpoint in (*listen, *connect):
        if not endpoint.startswith("tls/"):
            raise KeyringError(f"endpoint {endpoint!r}: only tls/HOST:PORT endpoints are allowed in a secure profile")
    tls = {
        "root_ca_certificate": "../tls/ca.crt",
        "listen_certificate": f"../tls/{cn}.crt",
        "listen_private_key": f"../secrets/tls-{cn}.key",
        "connect_certificate": f"../tls/{cn}.crt",
        "connect_private_key": f"../secrets/tls-{cn}.key",
        "enable_mtls": True,
        "verify_name_on_connect": False,
        "close_link_on_expiration": True,
    }
    config = {
        "mode": "peer",
        "listen": {"endpoints": list(listen)},
        "connect": {"endpoints": list(connect)},
        "scouting": {"multicast": {"enabled": bool(multicast)}, "gossip": {"enabled": bool(multicast)}},
        "transport": {"link": {"protocols": ["tls"], "tls": tls}},
        "access_control": access_control(swarm, roster),
    }
    head = (
        f"// shiner-uav secure Zenoh profile for {identity_name(identity)} of swarm {swarm!r}\n"
        f"// (generated by `shiner-uav keys zenoh-config`; certificate CN {cn}).\n"
        "// TLS only, mutual authentication against the swarm CA, access control: this\n"
        "// identity may put only its own keys; every peer enforces the same rules on what it\n"
        "// receives. File paths are relative to this file (resolved by shiner-uav).\n"
        "// Edit listen/connect with `keys zenoh-config --listen/--connect`, not by hand.\n"
    )
    return head + json.dumps(config, indent=2) + "\n"


def ensure_certificates(ring: Keyring, identities: Sequence[int | str], *, renew: bool = False) -> list[str]:
    """Create the swarm CA (once) and a certificate per identity that lacks one (all with
    `renew`); returns the common names written. Needs the full keyring (the CA key)."""
    if ring.kind != "swarm":
        raise KeyringError(f"{ring.path}: certificates are made in the operator's full keyring, not a {ring.kind} bundle")
    written: list[str] = []
    if ring.secret_path("tls-ca.key").exists():
        ca_key = certs.load_key(ring.read_secret("tls-ca.key"))
        ca_cert = certs.load_cert(ring.read_public("tls/ca.crt"))
    else:
        ca_key = certs.new_key()
        ca_cert = certs.make_ca(ring.swarm, ca_key)
        ring.write_secret("tls-ca.key", certs.key_pem(ca_key))
        ring.write_public("tls/ca.crt", certs.cert_pem(ca_cert))
        written.append(certs.cert_common_name(ca_cert))
    for identity in identities:
        cn = certs.common_name(ring.swarm, identity)
        if not renew and (ring.path / "tls" / f"{cn}.crt").exists() and ring.secret_path(f"tls-{cn}.key").exists():
            continue
        key = certs.new_key()
        ring.write_secret(f"tls-{cn}.key", certs.key_pem(key))
        ring.write_public(f"tls/{cn}.crt", certs.cert_pem(certs.make_leaf(cn, key, ca_cert, ca_key)))
        written.append(cn)
    return written


def write_profiles(
    ring: Keyring,
    *,
    listen: Sequence[str] = (DEFAULT_LISTEN,),
    connect: Sequence[str] = (),
    multicast: bool = True,
    renew: bool = False,
) -> list[str]:
    """Certificates and a profile (zenoh/<who>.json5) for every active identity; returns
    the profile paths written."""
    roster = ring.roster()
    identities: list[int | str] = [s for s, e in sorted(roster.drones.items()) if not e.revoked]
    if roster.operator is not None and not roster.operator.revoked:
        identities.append(OPERATOR)
    ensure_certificates(ring, identities, renew=renew)
    for sysid, entry in roster.drones.items():  # a revoked identity keeps no profile here
        if entry.revoked:
            (ring.path / "zenoh" / f"{identity_name(sysid)}.json5").unlink(missing_ok=True)
    out = []
    for identity in identities:
        text = build_profile(ring.swarm, identity, roster, listen=listen, connect=connect, multicast=multicast)
        out.append(str(ring.write_public(f"zenoh/{identity_name(identity)}.json5", text.encode())))
    return out
