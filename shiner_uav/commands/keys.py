"""`shiner-uav keys`: the swarm keyring (identities, roster, bundles, TLS profiles, MAVLink keys)."""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from typing import Any

from shiner_uav.config import ConfigError, UsageError

EPILOG = """\
typical use, on the operator's computer:
  shiner-uav keys init --swarm alpha --sysids 1-20 --out ~/alpha-keys
  shiner-uav keys zenoh-config --dir ~/alpha-keys --connect tls/10.0.0.11:7447 ...
  shiner-uav keys export --dir ~/alpha-keys --sysid 3 --out /media/usb/drone-3
  shiner-uav keys mavlink --dir ~/alpha-keys --sysid 3 --connect /dev/ttyACM0,115200
then copy drone-3/ to drone 3's companion (e.g. /etc/shiner-uav/keys, owned by the agent's
user) and run the agent with it. After `keys add` or `keys revoke`, copy the new roster.toml
(and regenerated zenoh profiles) to every drone and ground station.
"""


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("keys", help="swarm keyring: identities, roster, TLS profiles, MAVLink keys",
                              description=__doc__, epilog=EPILOG,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="keys_command", metavar="ACTION", parser_class=type(p))
    sub.required = True

    init = sub.add_parser("init", help="create a keyring: a key pair per sysid, an operator key, the roster")
    init.add_argument("--swarm", required=True, help="swarm name (the <swarm> of shiner/<swarm>/...)")
    init.add_argument("--sysids", required=True, help="sysids, e.g. 1-20 or 1,4,7-9")
    init.add_argument("--out", required=True, metavar="DIR", help="new keyring directory")
    init.add_argument("--no-operator", action="store_true", help="no operator key (add one later)")
    init.set_defaults(run=_init)

    show = sub.add_parser("show", help="list identities, fingerprints, revocations and what secrets are here")
    _dir(show)
    show.add_argument("--json", action="store_true", help="one JSON object on stdout")
    show.set_defaults(run=_show)

    for name, helptext, run in (("add", "add an identity (or give one a new key with --replace)", _add),
                                ("revoke", "revoke an identity (its messages are refused)", _revoke)):
        q = sub.add_parser(name, help=helptext)
        _dir(q)
        _identity(q)
        if name == "add":
            q.add_argument("--public-key", default=None, metavar="B64",
                           help="register a public key generated elsewhere (no secret is stored here)")
            q.add_argument("--replace", action="store_true", help="replace an existing identity's key")
        q.set_defaults(run=run)

    export = sub.add_parser("export", help="write one drone's (or the ground station's) bundle")
    _dir(export)
    _identity(export)
    export.add_argument("--out", required=True, metavar="DIR", help="new bundle directory")
    export.set_defaults(run=_export)

    zc = sub.add_parser("zenoh-config", help="TLS certificates and Zenoh profiles with mTLS and access control")
    _dir(zc)
    zc.add_argument("--listen", action="append", metavar="ENDPOINT",
                    help="listen endpoint of every profile (repeatable; default tls/0.0.0.0:7447)")
    zc.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                    help="endpoint to connect to, e.g. tls/10.0.0.12:7447 (repeatable)")
    zc.add_argument("--no-multicast", action="store_true", help="no multicast scouting (explicit --connect only)")
    zc.add_argument("--renew", action="store_true", help="issue new certificates for every identity")
    zc.set_defaults(run=_zenoh_config)

    mav = sub.add_parser("mavlink", help="create a vehicle's MAVLink signing key and send it SETUP_SIGNING")
    _dir(mav)
    mav.add_argument("--sysid", type=int, required=True, help="the vehicle's sysid")
    mav.add_argument("--connect", required=True, help="pymavlink connection to the vehicle (USB/cable on the bench)")
    mav.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the vehicle (default 10)")
    mav.set_defaults(run=_mavlink)


def _dir(p: argparse.ArgumentParser) -> None:
    p.add_argument("--dir", required=True, metavar="DIR", help="the keyring directory")


def _identity(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--sysid", type=int, help="a drone's sysid")
    g.add_argument("--operator", action="store_true", help="the operator (ground station) identity")


def _who(args: argparse.Namespace) -> int | str:
    from shiner_uav.bus.keyexpr import validate_sysid

    if args.operator:
        return "operator"
    try:
        return validate_sysid(args.sysid)
    except ValueError as exc:
        raise UsageError(f"--sysid: {exc}") from None


def _open(args: argparse.Namespace):
    from shiner_uav.keys.keyring import Keyring, KeyringError

    try:
        return Keyring.open(args.dir)
    except KeyringError as exc:
        raise ConfigError(str(exc)) from None


def _fingerprint(public_key: bytes) -> str:
    return hashlib.sha256(public_key).hexdigest()[:16]


def _guard(fn):
    """KeyringError -> ConfigError (a one-line error, exit 2)."""
    def wrapped(args: argparse.Namespace) -> int:
        from shiner_uav.keys.keyring import KeyringError

        try:
            return fn(args)
        except KeyringError as exc:
            raise ConfigError(str(exc)) from None
    return wrapped


@_guard
def _init(args: argparse.Namespace) -> int:
    from shiner_uav.bus.keyexpr import validate_swarm
    from shiner_uav.keys.keyring import Keyring
    from shiner_uav.keys.roster import parse_sysids

    try:
        validate_swarm(args.swarm)
        sysids = parse_sysids(args.sysids)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    ring = Keyring.create(args.out, args.swarm, sysids, operator=not args.no_operator)
    print(f"keyring of swarm {args.swarm!r} in {ring.path}: {len(sysids)} drone key(s)"
          f"{'' if args.no_operator else ' and an operator key'}; secrets in {ring.path / 'secrets'} (0600)")
    print(f"next: shiner-uav keys zenoh-config --dir {ring.path}; shiner-uav keys export --dir {ring.path} --sysid N --out DIR")
    return 0


@_guard
def _show(args: argparse.Namespace) -> int:
    from shiner_uav.keys.keyring import check_secret_file, identity_name, KeyringError

    ring = _open(args)
    roster = ring.roster()
    rows = []
    entries: list[tuple[int | str, Any]] = [(s, e) for s, e in sorted(roster.drones.items())]
    if roster.operator is not None:
        entries.append(("operator", roster.operator))
    for who, entry in entries:
        secret = ring.secret_path(f"{identity_name(who)}.key")
        problem = ""
        if secret.exists():
            try:
                check_secret_file(secret)
            except KeyringError as exc:
                problem = str(exc)
        rows.append({"identity": who, "fingerprint": _fingerprint(entry.public_key), "revoked": entry.revoked,
                     "secret_here": secret.exists(), "problem": problem,
                     "mavlink_key_here": who != "operator" and ring.secret_path(f"mavlink-{who}.key").exists()})
    if args.json:
        print(json.dumps({"swarm": ring.swarm, "kind": ring.kind, "sysid": ring.sysid, "path": str(ring.path),
                          "identities": rows}))
        return 0
    print(f"keyring {ring.path}: swarm {ring.swarm!r}, {ring.kind}" + (f" bundle of sysid {ring.sysid}" if ring.sysid else ""))
    for r in rows:
        flags = ["REVOKED" if r["revoked"] else "active", "secret here" if r["secret_here"] else "no secret"]
        if r["mavlink_key_here"]:
            flags.append("mavlink key")
        print(f"  {str(r['identity']):>8}  {r['fingerprint']}  {', '.join(flags)}")
        if r["problem"]:
            print(f"            PROBLEM: {r['problem']}")
    return 0


@_guard
def _add(args: argparse.Namespace) -> int:
    import base64
    import binascii

    ring = _open(args)
    who = _who(args)
    raw = None
    if args.public_key is not None:
        try:
            raw = base64.b64decode(args.public_key, validate=True)
        except (binascii.Error, ValueError):
            raise UsageError("--public-key: not base64") from None
    public = ring.add(who, raw, replace=args.replace)
    print(f"{who}: key {_fingerprint(public)} in the roster of {ring.swarm!r}; copy {ring.path / 'roster.toml'} "
          "to every drone and ground station")
    return 0


@_guard
def _revoke(args: argparse.Namespace) -> int:
    ring = _open(args)
    who = _who(args)
    ring.revoke(who)
    print(f"{who}: revoked in {ring.path / 'roster.toml'}; copy it to every drone and ground station and "
          f"regenerate the Zenoh profiles (shiner-uav keys zenoh-config --dir {ring.path})")
    return 0


@_guard
def _export(args: argparse.Namespace) -> int:
    ring = _open(args)
    who = _who(args)
    bundle = ring.export_bundle(who, args.out)
    files = sorted(str(p.relative_to(bundle.path)) for p in bundle.path.rglob("*") if p.is_file())
    print(f"bundle of {who} in {bundle.path}: {', '.join(files)}")
    if not (bundle.path / "zenoh").exists():
        print("(no Zenoh TLS profile yet: run `shiner-uav keys zenoh-config` first to include one)")
    return 0


@_guard
def _zenoh_config(args: argparse.Namespace) -> int:
    from shiner_uav.keys.zenoh_profiles import DEFAULT_LISTEN, write_profiles

    ring = _open(args)
    paths = write_profiles(ring, listen=args.listen or [DEFAULT_LISTEN], connect=args.connect,
                           multicast=not args.no_multicast, renew=args.renew)
    print(f"{len(paths)} Zenoh profile(s) with TLS, mTLS and access control in {ring.path / 'zenoh'}")
    return 0


@_guard
def _mavlink(args: argparse.Namespace) -> int:
    from shiner_uav.keys.mavlink_signing import ProvisioningError, provision

    ring = _open(args)
    args.operator = False
    sysid = _who(args)
    key = ring.mavlink_key(sysid, create=True)  # type: ignore[arg-type]
    try:
        result = provision(args.connect, sysid, key, timeout_s=args.timeout)  # type: ignore[arg-type]
    except ProvisioningError as exc:
        print(f"shiner-uav keys mavlink: error: {exc}", file=sys.stderr)
        return 1
    where = ring.secret_path(f"mavlink-{sysid}.key")
    if result.confirmed:
        print(f"sysid {sysid}: MAVLink signing key {where} provisioned ({result.detail}); "
              f"give the agent --signing-key {where}")
        return 0
    print(f"sysid {sysid}: {result.detail}", file=sys.stderr)
    return 1


__all__ = ["register"]
