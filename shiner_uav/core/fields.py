"""Environment fields: brightness as a function of position (north_m, east_m).

Shared by the simulator, the mock vehicle's sensor and the plots. Each field
is configured from a TOML table whose `kind` picks the shape:

- "cone":      b = offset + slope * |p - centre|, the paper's |p - rho|
- "dark_spot": b = ambient - depth * exp(-|p - centre|^2 / (2 width^2)), smooth
- "spots":     several dark spots of different depth, b = max(0, ambient - sum of wells)
- "raster":    a 2-D array of values (read from a .npy or an image by
               shiner_uav.field_files), bilinear between cell centres

Pure: tables and arrays in, fields out. Reading the TOML, .npy and image files
belongs to the edge (shiner_uav.field_files); nothing here opens a file.
"""

from __future__ import annotations

from typing import Any, Protocol, Union

import msgspec
import numpy as np

from shiner_uav.config import ConfigError, decode, require_finite, require_non_negative, require_positive


class Field(Protocol):
    """Brightness over the swarm frame."""

    darkest_ne_m: np.ndarray

    def brightness(self, ne_m: np.ndarray) -> np.ndarray:
        """Brightness at (..., 2) points (north_m, east_m); shape (...)."""
        ...


def _as_points(ne_m: np.ndarray) -> np.ndarray:
    points = np.asarray(ne_m, dtype=float)
    if points.shape[-1] != 2:
        raise ValueError(f"points must have shape (..., 2), got {points.shape}")
    return points


def _sq_dist(points: np.ndarray, centre: tuple[float, float]) -> np.ndarray:
    return (points[..., 0] - centre[0]) ** 2 + (points[..., 1] - centre[1]) ** 2


class ConeField(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True, tag="cone", tag_field="kind"):
    """The paper's field, b = offset + slope * |p - centre| (brightness per metre of distance)."""

    centre_ne_m: tuple[float, float] = (0.0, 0.0)
    slope: float = 1.0
    offset: float = 0.0

    def __post_init__(self) -> None:
        require_finite(self, "offset")
        require_positive(self, "slope")
        _check_point(self.centre_ne_m, "centre_ne_m")

    @property
    def darkest_ne_m(self) -> np.ndarray:
        return np.array(self.centre_ne_m, dtype=float)

    def brightness(self, ne_m: np.ndarray) -> np.ndarray:
        return self.offset + self.slope * np.sqrt(_sq_dist(_as_points(ne_m), self.centre_ne_m))


class Spot(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One Gaussian dark well: centre (m), width (m, the standard deviation), depth (brightness)."""

    centre_ne_m: tuple[float, float]
    width_m: float
    depth: float

    def __post_init__(self) -> None:
        require_positive(self, "width_m", "depth")
        _check_point(self.centre_ne_m, "centre_ne_m")

    def well(self, points: np.ndarray) -> np.ndarray:
        return self.depth * np.exp(-_sq_dist(points, self.centre_ne_m) / (2.0 * self.width_m**2))


class DarkSpotField(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True, tag="dark_spot", tag_field="kind"):
    """A smooth dark spot: b = ambient - depth * exp(-d^2 / (2 width^2))."""

    centre_ne_m: tuple[float, float] = (0.0, 0.0)
    width_m: float = 1.0
    depth: float = 1.0
    ambient: float = 1.0

    def __post_init__(self) -> None:
        require_positive(self, "width_m", "depth")
        require_finite(self, "ambient")
        _check_point(self.centre_ne_m, "centre_ne_m")

    @property
    def darkest_ne_m(self) -> np.ndarray:
        return np.array(self.centre_ne_m, dtype=float)

    def brightness(self, ne_m: np.ndarray) -> np.ndarray:
        spot = Spot(centre_ne_m=self.centre_ne_m, width_m=self.width_m, depth=self.depth)
        return self.ambient - spot.well(_as_points(ne_m))


class SpotsField(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True, tag="spots", tag_field="kind"):
    """Several dark wells of different depth: b = max(0, ambient - sum of wells).

    A shallow well is a local minimum the swarm can sit in for a while; the
    rule's randomness is what lets it leave for the deepest one.
    """

    ambient: float = 1.0
    spots: tuple[Spot, ...] = ()

    def __post_init__(self) -> None:
        require_non_negative(self, "ambient")
        if not self.spots:
            raise ValueError("`spots` must list at least one spot")

    @property
    def darkest_ne_m(self) -> np.ndarray:
        # The deepest well's centre, refined on a fine local grid because
        # neighbouring wells shift the minimum slightly.
        deepest = max(self.spots, key=lambda s: s.depth)
        c = np.array(deepest.centre_ne_m)
        offsets = np.linspace(-deepest.width_m, deepest.width_m, 81)
        grid = np.stack(np.meshgrid(offsets + c[0], offsets + c[1], indexing="ij"), axis=-1)
        values = self.brightness(grid)
        i, j = np.unravel_index(np.argmin(values), values.shape)
        return grid[i, j].copy()

    def brightness(self, ne_m: np.ndarray) -> np.ndarray:
        points = _as_points(ne_m)
        total = np.zeros(points.shape[:-1])
        for spot in self.spots:
            total = total + spot.well(points)
        return np.maximum(0.0, self.ambient - total)


class RasterField(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True, tag="raster", tag_field="kind"):
    """A brightness map from a .npy array or an image (.png, .jpg, ...), like a map: row 0 is north.

    path             file, relative to the TOML file that names it (read at the edge)
    cell_m           distance between cell centres (m)
    north_west_ne_m  (north, east) of the centre of the top-left cell
    scale, offset    brightness = offset + scale * value (image values are 0..1)
    Outside the raster the nearest edge value holds.
    """

    path: str
    cell_m: float
    north_west_ne_m: tuple[float, float] = (0.0, 0.0)
    scale: float = 1.0
    offset: float = 0.0

    def __post_init__(self) -> None:
        require_positive(self, "cell_m")
        require_finite(self, "scale", "offset")
        _check_point(self.north_west_ne_m, "north_west_ne_m")


class Raster:
    """A RasterField with its values: brightness = offset + scale * value, bilinear between cell centres.

    values: the raw (rows, cols) array (image grey levels in 0..1); ValueError unless it is
    a finite 2-D array of at least 2 x 2.
    """

    def __init__(self, spec: RasterField, values: np.ndarray) -> None:
        raw = np.asarray(values, dtype=float)
        if raw.ndim != 2 or min(raw.shape) < 2:
            raise ValueError(f"need a 2-D array of at least 2x2, got shape {raw.shape}")
        if not np.isfinite(raw).all():
            raise ValueError("contains NaN or infinite values")
        self.spec = spec
        self.values = spec.offset + spec.scale * raw
        row, col = np.unravel_index(np.argmin(self.values), self.values.shape)
        self.darkest_ne_m = np.array(self._cell_to_ne(row, col))

    def _cell_to_ne(self, row: float, col: float) -> tuple[float, float]:
        n0, e0 = self.spec.north_west_ne_m
        return n0 - row * self.spec.cell_m, e0 + col * self.spec.cell_m

    def brightness(self, ne_m: np.ndarray) -> np.ndarray:
        from scipy.ndimage import map_coordinates

        points = _as_points(ne_m)
        n0, e0 = self.spec.north_west_ne_m
        rows = (n0 - points[..., 0]) / self.spec.cell_m
        cols = (points[..., 1] - e0) / self.spec.cell_m
        coords = np.stack((rows.reshape(-1), cols.reshape(-1)))
        return map_coordinates(self.values, coords, order=1, mode="nearest").reshape(points.shape[:-1])


FieldConfig = Union[ConeField, DarkSpotField, SpotsField, RasterField]


def _check_point(point: tuple[float, float], name: str) -> None:
    if not all(np.isfinite(point)):
        raise ValueError(f"`{name}` must be finite, got {point}")


FIELD_KINDS = ("cone", "dark_spot", "spots", "raster")


def field_spec(table: dict[str, Any], where: str = "[field]") -> FieldConfig:
    """The typed field description of a TOML table with `kind` = cone | dark_spot | spots | raster.

    ConfigError naming the bad key. A raster's values are not part of the table: give them
    to `build_field` (shiner_uav.field_files reads them from the file the table names).
    """
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: expected a table, got {type(table).__name__}")
    if "kind" not in table:
        raise ConfigError(f"{where}: missing `kind` (one of {', '.join(FIELD_KINDS)})")
    if table["kind"] not in FIELD_KINDS:
        raise ConfigError(f"{where}: unknown field kind {table['kind']!r} (one of {', '.join(FIELD_KINDS)})")
    return decode(table, FieldConfig, where)


def build_field(spec: FieldConfig, raster_values: np.ndarray | None = None) -> Field:
    """The Field a description stands for; a raster needs its `raster_values` (ValueError if bad)."""
    if isinstance(spec, RasterField):
        if raster_values is None:
            raise ValueError("a raster field needs its values (read them with shiner_uav.field_files)")
        return Raster(spec, raster_values)
    return spec
