"""The keyring: the only code that reads or writes key files.

A keyring is a directory::

    keyring.toml            what this keyring is: swarm, kind ("swarm" = the operator's full
                            keyring, "drone" = one drone's bundle, "ground" = a ground station's)
    roster.toml             public keys of every sysid and of the operator (roster.py)
    secrets/                0700; every file in it 0600 and refused if group/other-readable
      drone-<N>.key         Ed25519 private key of sysid N (PKCS#8 PEM)
      operator.key          Ed25519 private key of the operator (signs swarm commands)
      mavlink-<N>.key       sysid N's 32-byte MAVLink 2 signing key (hex)
      tls-ca.key, tls-<cn>.key   TLS private keys (certs.py)
    state/<who>.stamp       the last signing stamp persisted (security.Signer floor), 0600
    tls/ca.crt, tls/<cn>.crt    certificates (public)
    zenoh/<who>.json5       Zenoh profiles with TLS + ACL (zenoh_profiles.py)

A drone gets only its own bundle (`export_bundle(sysid)`: the roster, its own secret keys, its
certificate and Zenoh profile, the CA certificate; never another drone's or the operator's
secret). Secret files are created 0600 inside a 0700 directory; a secret file readable by
group or others is refused with a one-line error naming the chmod that fixes it.
"""

from __future__ import annotations

import os
import stat
import sys
import time
from pathlib import Path

from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from shiner_uav.bus.keyexpr import validate_swarm, validate_sysid
from shiner_uav.keys.roster import OPERATOR, Roster, RosterError, roster_from_toml_dict

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

import tomli_w

KEYRING_FORMAT = 1
KINDS = ("swarm", "drone", "ground")
STAMP_MARGIN_S = 2.0
PERSIST_EVERY_S = 10.0


class KeyringError(Exception):
    """A keyring problem in one line naming the file (missing, malformed, too open)."""


def identity_name(identity: int | str) -> str:
    """"operator" or "drone-<N>": the stem of an identity's files."""
    return OPERATOR if identity == OPERATOR else f"drone-{validate_sysid(identity)}"  # type: ignore[arg-type]


def parse_identity(text: str) -> int | str:
    """"operator" or a sysid given as text."""
    if text == OPERATOR:
        return OPERATOR
    try:
        return validate_sysid(int(text))
    except ValueError:
        raise KeyringError(f"bad identity {text!r}: a sysid 1..255 or 'operator'") from None


def _write(path: Path, data: bytes, secret: bool) -> None:
    """Write atomically (temporary file + rename); secrets 0600, the rest 0644."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if secret:
        os.chmod(path.parent, 0o700)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600 if secret else 0o644)
    try:
        os.fchmod(fd, 0o600 if secret else 0o644)
        os.write(fd, data)
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, path)


def check_secret_file(path: Path) -> None:
    """KeyringError unless `path` is a regular file that only its owner can read."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise KeyringError(f"{path}: secret key file not found") from None
    if not stat.S_ISREG(st.st_mode):
        raise KeyringError(f"{path}: not a regular file")
    mode = stat.S_IMODE(st.st_mode)
    if mode & 0o077:
        raise KeyringError(f"{path}: secret key readable by group or others (mode {mode:04o}); "
                           f"refusing it: chmod 600 {path}")


class Keyring:
    """One keyring directory (see the module docstring). Open with `Keyring.open(path)`."""

    def __init__(self, path: Path, swarm: str, kind: str, sysid: int | None) -> None:
        self.path = Path(path)
        self.swarm = swarm
        self.kind = kind
        self.sysid = sysid

    # ------------------------------------------------------------------ create / open

    @classmethod
    def create(cls, path: str | Path, swarm: str, sysids: list[int], *, kind: str = "swarm",
               operator: bool = True) -> Keyring:
        """A new keyring: a key pair per sysid, an operator key (if `operator`), the roster."""
        path = Path(path)
        validate_swarm(swarm)
        if (path / "keyring.toml").exists():
            raise KeyringError(f"{path} is already a keyring (of swarm "
                               f"{cls.open(path).swarm!r}); use `keys add` to add identities")
        if path.exists() and any(path.iterdir()):
            raise KeyringError(f"{path} exists and is not empty; give a new directory")
        path.mkdir(parents=True, exist_ok=True)
        os.chmod(path, 0o700)
        ring = cls(path, swarm, kind, None)
        roster = Roster(swarm)
        for sysid in sysids:
            roster = roster.with_drone(sysid, ring._new_secret(sysid))
        if operator:
            roster = roster.with_operator(ring._new_secret(OPERATOR))
        ring.save_roster(roster)
        ring._write_meta()
        return ring

    @classmethod
    def open(cls, path: str | Path) -> Keyring:
        """An existing keyring; KeyringError naming the file if it is not one."""
        path = Path(path)
        meta_path = path / "keyring.toml"
        try:
            meta = tomllib.loads(meta_path.read_text())
        except FileNotFoundError:
            raise KeyringError(f"{path}: not a keyring (no keyring.toml; create one with `shiner-uav keys init`)") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise KeyringError(f"{meta_path}: malformed TOML: {exc}") from None
        if meta.get("format") != KEYRING_FORMAT or meta.get("kind") not in KINDS:
            raise KeyringError(f"{meta_path}: format must be {KEYRING_FORMAT} and kind one of {', '.join(KINDS)}")
        try:
            swarm = validate_swarm(meta.get("swarm"))  # type: ignore[arg-type]
            sysid = validate_sysid(meta["sysid"]) if "sysid" in meta else None
        except ValueError as exc:
            raise KeyringError(f"{meta_path}: {exc}") from None
        return cls(path, swarm, meta["kind"], sysid)

    def _write_meta(self) -> None:
        meta: dict = {"format": KEYRING_FORMAT, "swarm": self.swarm, "kind": self.kind,
                      "created_unix_s": int(time.time())}
        if self.sysid is not None:
            meta["sysid"] = self.sysid
        _write(self.path / "keyring.toml", tomli_w.dumps(meta).encode(), secret=False)

    # ------------------------------------------------------------------ roster

    def roster(self) -> Roster:
        """The roster (public keys); KeyringError naming the file if unusable."""
        path = self.path / "roster.toml"
        try:
            roster = roster_from_toml_dict(tomllib.loads(path.read_text()), str(path))
        except FileNotFoundError:
            raise KeyringError(f"{path}: roster not found") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise KeyringError(f"{path}: malformed TOML: {exc}") from None
        except RosterError as exc:
            raise KeyringError(str(exc)) from None
        if roster.swarm != self.swarm:
            raise KeyringError(f"{path}: roster of swarm {roster.swarm!r} in a keyring of swarm {self.swarm!r}")
        return roster

    def save_roster(self, roster: Roster) -> None:
        _write(self.path / "roster.toml", tomli_w.dumps(roster.to_toml_dict()).encode(), secret=False)

    # ------------------------------------------------------------------ secrets

    def secret_path(self, name: str) -> Path:
        return self.path / "secrets" / name

    def read_secret(self, name: str) -> bytes:
        """The bytes of secrets/`name`, refused if group/other-readable."""
        path = self.secret_path(name)
        check_secret_file(path)
        return path.read_bytes()

    def write_secret(self, name: str, data: bytes) -> Path:
        path = self.secret_path(name)
        _write(path, data, secret=True)
        return path

    def write_public(self, relpath: str, data: bytes) -> Path:
        path = self.path / relpath
        _write(path, data, secret=False)
        return path

    def read_public(self, relpath: str) -> bytes:
        path = self.path / relpath
        try:
            return path.read_bytes()
        except FileNotFoundError:
            raise KeyringError(f"{path}: not found") from None

    def has_secret(self, identity: int | str) -> bool:
        return self.secret_path(f"{identity_name(identity)}.key").exists()

    def _new_secret(self, identity: int | str) -> bytes:
        key = Ed25519PrivateKey.generate()
        pem = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                serialization.NoEncryption())
        self.write_secret(f"{identity_name(identity)}.key", pem)
        return key.public_key().public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)

    def secret_key(self, identity: int | str) -> Ed25519PrivateKey:
        """The Ed25519 private key of a sysid or of "operator" (permission-checked)."""
        name = f"{identity_name(identity)}.key"
        pem = self.read_secret(name)
        try:
            key = serialization.load_pem_private_key(pem, password=None)
        except (ValueError, TypeError):
            raise KeyringError(f"{self.secret_path(name)}: not an unencrypted PEM private key") from None
        if not isinstance(key, Ed25519PrivateKey):
            raise KeyringError(f"{self.secret_path(name)}: not an Ed25519 key")
        public = key.public_key().public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)
        entry = self.roster().entry(identity)
        if entry is None or entry.public_key != public:
            raise KeyringError(f"{self.secret_path(name)}: does not match the roster's key for "
                               f"{identity_name(identity)} (run `keys add` or copy the current roster)")
        return key

    # ------------------------------------------------------------------ roster edits

    def add(self, identity: int | str, public_key: bytes | None = None, *, replace: bool = False) -> bytes:
        """Add (or with `replace`, replace) an identity: a new key pair here, or only the
        given `public_key` (a key generated on the drone). Returns the public key."""
        self._full_only("add identities")
        roster = self.roster()
        entry = roster.entry(identity)
        if entry is not None and not entry.revoked and not replace:
            raise KeyringError(f"{identity_name(identity)} is already in the roster; --replace to give it a new key")
        if public_key is None:
            public_key = self._new_secret(identity)
        else:
            self.secret_path(f"{identity_name(identity)}.key").unlink(missing_ok=True)
        try:
            roster = (roster.with_operator(public_key) if identity == OPERATOR
                      else roster.with_drone(identity, public_key))  # type: ignore[arg-type]
        except RosterError as exc:
            raise KeyringError(str(exc)) from None
        self.save_roster(roster)
        return public_key

    def revoke(self, identity: int | str) -> None:
        """Revoke an identity in the roster and delete its secret key here."""
        self._full_only("revoke identities")
        try:
            self.save_roster(self.roster().revoked(identity))
        except RosterError as exc:
            raise KeyringError(str(exc)) from None
        self.secret_path(f"{identity_name(identity)}.key").unlink(missing_ok=True)

    def _full_only(self, what: str) -> None:
        if self.kind != "swarm":
            raise KeyringError(f"{self.path} is a {self.kind} bundle: {what} in the operator's full keyring, "
                               "then copy its roster.toml here")

    # ------------------------------------------------------------------ signing stamps

    def stamp_floor_us(self, identity: int | str) -> int:
        """The floor for the next signing stamp: last persisted stamp + the persist period +
        a margin (0 if none was persisted)."""
        path = self.path / "state" / f"{identity_name(identity)}.stamp"
        try:
            saved = int(path.read_text().strip())
        except (FileNotFoundError, ValueError):
            return 0
        return saved + int((PERSIST_EVERY_S + STAMP_MARGIN_S) * 1e6)

    def save_stamp(self, identity: int | str, stamp_us: int) -> None:
        try:
            _write(self.path / "state" / f"{identity_name(identity)}.stamp", f"{stamp_us}\n".encode(), secret=True)
        except OSError:  # a read-only keyring: the clock alone orders stamps (logged by the caller)
            pass

    def bus_security(self, identity: int | str, *, window=None, verify_rate_hz: float = 50.0,
                     min_interval_s: float = 0.0):
        """A secure BusSecurity for `identity`: its signer (stamps persisted in state/) and
        the roster (see security.Verifier for the other arguments)."""
        from shiner_uav.bus.security import BusSecurity, Signer

        key = self.secret_key(identity)
        signer = Signer(identity, key, floor_us=self.stamp_floor_us(identity),
                        persist=lambda us: self.save_stamp(identity, us), persist_every_s=PERSIST_EVERY_S)
        return BusSecurity(signer, self.roster(), window=window, verify_rate_hz=verify_rate_hz,
                           min_interval_s=min_interval_s)

    # ------------------------------------------------------------------ MAVLink

    def mavlink_key(self, sysid: int, *, create: bool = False) -> bytes:
        """sysid's 32-byte MAVLink 2 signing key (created with `create` if missing)."""
        name = f"mavlink-{validate_sysid(sysid)}.key"
        if create and not self.secret_path(name).exists():
            self.write_secret(name, os.urandom(32).hex().encode() + b"\n")
        text = self.read_secret(name).decode(errors="replace").strip()
        try:
            key = bytes.fromhex(text)
        except ValueError:
            key = b""
        if len(key) != 32:
            raise KeyringError(f"{self.secret_path(name)}: not a 32-byte hex MAVLink signing key")
        return key

    # ------------------------------------------------------------------ bundles

    def export_bundle(self, identity: int | str, out: str | Path) -> Keyring:
        """A keyring for one drone (or the ground station, identity "operator") at `out`:
        the roster, that identity's own secrets and TLS/Zenoh files, the CA certificate."""
        out = Path(out)
        self.secret_key(identity)  # present, private and matching the roster
        kind = "ground" if identity == OPERATOR else "drone"
        bundle = Keyring.create(out, self.swarm, [], kind=kind, operator=False)
        bundle.sysid = None if identity == OPERATOR else identity  # type: ignore[assignment]
        bundle._write_meta()
        bundle.save_roster(self.roster())
        stem = identity_name(identity)
        bundle.write_secret(f"{stem}.key", self.read_secret(f"{stem}.key"))
        names = [f"mavlink-{identity}.key"] if identity != OPERATOR else []
        from shiner_uav.keys.certs import common_name

        cn = common_name(self.swarm, identity)
        names.append(f"tls-{cn}.key")
        for name in names:
            if self.secret_path(name).exists():
                bundle.write_secret(name, self.read_secret(name))
        for rel in ("tls/ca.crt", f"tls/{cn}.crt"):
            if (self.path / rel).exists():
                bundle.write_public(rel, self.read_public(rel))
        profile = self.path / "zenoh" / f"{stem}.json5"
        if profile.exists():  # its file paths are relative to itself: the bundle can move
            bundle.write_public(f"zenoh/{stem}.json5", profile.read_bytes())
        return bundle
