"""Zenoh configuration files: profile names, JSON5 parsing, TLS file paths. One-line errors.

Imports zenoh (only the Zenoh bus and the tools that open sessions use this module).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import zenoh

from shiner_uav.bus.base import BusError

DEFAULT_PROFILE = "peer"
"""configs/zenoh/peer.json5: peer mode with multicast scouting."""

_RUST_LOCATION = re.compile(r"\s+at /\S+?\.rs:\d+\.?")


def resolve_zenoh_config(name_or_path: str | Path | None) -> Path:
    """A JSON5 path as given, or NAME resolved to configs/zenoh/NAME.json5 (None: "peer")."""
    from shiner_uav.config import config_dir

    if name_or_path is None:
        name_or_path = DEFAULT_PROFILE
    path = Path(name_or_path)
    if path.suffix or path.parent != Path("."):
        if not path.is_file():
            raise BusError(f"Zenoh config file not found: {path}")
        return path
    named = config_dir() / "zenoh" / f"{name_or_path}.json5"
    if not named.is_file():
        known = sorted(p.stem for p in (config_dir() / "zenoh").glob("*.json5"))
        raise BusError(f"unknown Zenoh profile {str(name_or_path)!r} (known: {', '.join(known) or 'none'})")
    return named


def one_line(exc: BaseException) -> str:
    """A Zenoh error as one line, without the Rust source locations."""
    return " ".join(_RUST_LOCATION.sub("", str(exc)).split())


_TLS_FILES = ("root_ca_certificate", "listen_certificate", "listen_private_key",
              "connect_certificate", "connect_private_key")
_TLS_SECRETS = ("listen_private_key", "connect_private_key")


def load_zenoh_config(name_or_path: str | Path | None) -> tuple[zenoh.Config, Path]:
    """Parse a Zenoh JSON5 config file; BusError naming the file if it is malformed.

    Relative TLS file paths (transport/link/tls/*) are resolved against the config file's
    directory (the keyring's profiles use them, so a bundle can move); a missing TLS file or
    a private key readable by group or others is refused, naming the file."""
    path = resolve_zenoh_config(name_or_path)
    try:
        config = zenoh.Config.from_file(str(path))
    except zenoh.ZError as exc:
        raise BusError(f"{path}: malformed Zenoh config: {one_line(exc)}") from None
    for field in _TLS_FILES:
        value = json.loads(config.get_json(f"transport/link/tls/{field}"))
        if not isinstance(value, str):
            continue
        file = Path(value) if Path(value).is_absolute() else (path.parent / value).resolve()
        if not file.is_file():
            raise BusError(f"{path}: transport/link/tls/{field}: file not found: {file}")
        if field in _TLS_SECRETS:
            from shiner_uav.keys.keyring import KeyringError, check_secret_file

            try:
                check_secret_file(file)
            except KeyringError as exc:
                raise BusError(str(exc)) from None
        config.insert_json5(f"transport/link/tls/{field}", json.dumps(str(file)))
    return config, path

