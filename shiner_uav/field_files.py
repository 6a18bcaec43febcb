"""Brightness fields from files: the [field] table of a TOML file, and raster values from .npy or images.

The edge around shiner_uav.core.fields (which stays pure: tables and arrays in,
fields out). The mock vehicle's `--field`, the simulator's and the field test's
scenarios all load their fields here.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from shiner_uav.config import ConfigError, load_toml
from shiner_uav.core.fields import Field, RasterField, build_field, field_spec


def read_raster_values(path: str | Path) -> np.ndarray:
    """The raw values of a raster file: a .npy array, or an image's grey levels scaled to 0..1."""
    path = Path(path)
    try:
        if path.suffix == ".npy":
            return np.load(path, allow_pickle=False).astype(float)
        from PIL import Image

        with Image.open(path) as image:
            return np.asarray(image.convert("L"), dtype=float) / 255.0
    except (OSError, ValueError) as exc:
        raise ConfigError(f"raster field {path}: cannot read: {exc}") from None


def field_from_config(table: dict[str, Any], where: str = "[field]", base_dir: str | Path = "") -> Field:
    """A Field from a TOML table (`kind` = cone | dark_spot | spots | raster); a raster's `path` is
    relative to base_dir (the directory of the TOML file that names it). ConfigError naming the problem."""
    spec = field_spec(table, where)
    if not isinstance(spec, RasterField):
        return build_field(spec)
    path = Path(spec.path)
    if not path.is_absolute() and base_dir:
        path = Path(base_dir) / path
    values = read_raster_values(path)
    try:
        return build_field(spec, values)
    except ValueError as exc:
        raise ConfigError(f"raster field {path}: {exc}") from None


def load_field(name_or_path: str | Path) -> Field:
    """The [field] table of a TOML file (a scenario or a field file); NAME is configs/fields/NAME.toml."""
    table, path = load_toml(name_or_path, "fields")
    if "field" not in table:
        raise ConfigError(f"{path}: no [field] table")
    return field_from_config(table["field"], where=f"{path}: [field]", base_dir=path.parent)
