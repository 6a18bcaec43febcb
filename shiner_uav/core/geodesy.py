"""WGS-84 geodetic <-> local NED around a reference point (pymap3d)."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pymap3d

from shiner_uav.config import require_finite


class GeoPoint(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A point on WGS-84: latitude and longitude in degrees, altitude in metres above MSL."""

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0

    def __post_init__(self) -> None:
        require_finite(self, "lat_deg", "lon_deg", "alt_m")
        if not -90.0 <= self.lat_deg <= 90.0:
            raise ValueError(f"`lat_deg` must be within [-90, 90], got {self.lat_deg}")
        if not -180.0 <= self.lon_deg <= 180.0:
            raise ValueError(f"`lon_deg` must be within [-180, 180], got {self.lon_deg}")


def geodetic_to_ned(lat_deg, lon_deg, alt_m, ref: GeoPoint):
    """(north_m, east_m, down_m) of a geodetic point in the NED frame tangent at ref."""
    return pymap3d.geodetic2ned(lat_deg, lon_deg, alt_m, ref.lat_deg, ref.lon_deg, ref.alt_m)


def ned_to_geodetic(north_m, east_m, down_m, ref: GeoPoint):
    """(lat_deg, lon_deg, alt_m) of a point given in the NED frame tangent at ref."""
    return pymap3d.ned2geodetic(north_m, east_m, down_m, ref.lat_deg, ref.lon_deg, ref.alt_m)


def parse_geopoint(text: str) -> GeoPoint:
    """GeoPoint from "LAT,LON,ALT" (ALT optional); ValueError naming the bad part."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) not in (2, 3):
        raise ValueError(f"expected LAT,LON[,ALT], got {text!r}")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise ValueError(f"expected numbers in LAT,LON[,ALT], got {text!r}") from None
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"LAT,LON,ALT must be finite, got {text!r}")
    return GeoPoint(lat_deg=values[0], lon_deg=values[1], alt_m=values[2] if len(values) == 3 else 0.0)


def horizontal_distance_m(a_ne_m: np.ndarray, b_ne_m: np.ndarray) -> np.ndarray:
    """Euclidean distance between (..., 2) north/east points."""
    d = np.asarray(a_ne_m, dtype=float) - np.asarray(b_ne_m, dtype=float)
    return np.hypot(d[..., 0], d[..., 1])
