"""Typed configuration loaded from TOML, with one-line errors naming the key."""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Any, TypeVar

import msgspec

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on Python 3.10 only
    import tomli as tomllib

T = TypeVar("T")


class ConfigError(Exception):
    """A configuration file or value is wrong; the message names what and where."""


class UsageError(Exception):
    """A command-line flag is wrong; the message names the flag."""


def config_dir() -> Path:
    """The configs/ directory: the clone's top level, or the copy inside the wheel."""
    clone = Path(__file__).resolve().parent.parent / "configs"
    if clone.is_dir():
        return clone
    import shiner_uav.configs as packaged  # the wheel maps configs/ to this package

    return Path(packaged.__path__[0])


def resolve(name_or_path: str | Path, kind: str) -> Path:
    """A path as given, or NAME resolved to configs/<kind>/NAME.toml."""
    path = Path(name_or_path)
    if path.suffix or path.parent != Path("."):
        if not path.is_file():
            raise ConfigError(f"{kind} file not found: {path}")
        return path
    named = config_dir() / kind / f"{name_or_path}.toml"
    if not named.is_file():
        known = sorted(p.stem for p in (config_dir() / kind).glob("*.toml"))
        raise ConfigError(f"unknown {kind} {name_or_path!r} (known: {', '.join(known) or 'none'})")
    return named


def load_toml(name_or_path: str | Path, kind: str) -> tuple[dict[str, Any], Path]:
    """Read a TOML file (or a named one under configs/<kind>/); returns (table, path)."""
    path = resolve(name_or_path, kind)
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh), path
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: malformed TOML: {exc}") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror}") from None


def decode(obj: Any, type_: type[T], where: str) -> T:
    """Convert a TOML table into a typed, frozen config object; errors name the key."""
    try:
        return msgspec.convert(obj, type_, strict=True)
    except msgspec.ValidationError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def require_finite(owner: object, *names: str) -> None:
    """Raise ValueError naming the first of `names` that is NaN or infinite."""
    for name in names:
        value = getattr(owner, name)
        if value is not None and not math.isfinite(value):
            raise ValueError(f"`{name}` must be finite, got {value}")


def require_non_negative(owner: object, *names: str) -> None:
    """Raise ValueError naming the first of `names` that is negative or not finite."""
    require_finite(owner, *names)
    for name in names:
        value = getattr(owner, name)
        if value is not None and value < 0:
            raise ValueError(f"`{name}` must be >= 0, got {value}")


def require_positive(owner: object, *names: str) -> None:
    """Raise ValueError naming the first of `names` that is not > 0."""
    require_finite(owner, *names)
    for name in names:
        value = getattr(owner, name)
        if value is not None and value <= 0:
            raise ValueError(f"`{name}` must be > 0, got {value}")
