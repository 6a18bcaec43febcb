"""Fast scalar NED -> WGS-84 geodetic around a fixed origin (pure math, no numpy).

The telemetry hot path converts every vehicle's position several times a second;
pymap3d is exact but costs tens of microseconds per scalar call. This does the same
conversion (NED -> ECEF by the origin's rotation, ECEF -> geodetic by Heikkinen's
closed form) in a few microseconds; tests hold it to pymap3d within 1e-9 degrees.
"""

from __future__ import annotations

import math

A_M = 6378137.0
F = 1.0 / 298.257223563
B_M = A_M * (1.0 - F)
E2 = F * (2.0 - F)
EP2 = E2 / (1.0 - E2)


class NedToGeodetic:
    """Converter for one origin (lat_deg, lon_deg, alt_m)."""

    def __init__(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        phi, lam = math.radians(lat_deg), math.radians(lon_deg)
        sp, cp, sl, cl = math.sin(phi), math.cos(phi), math.sin(lam), math.cos(lam)
        n = A_M / math.sqrt(1.0 - E2 * sp * sp)
        self.x0 = (n + alt_m) * cp * cl
        self.y0 = (n + alt_m) * cp * sl
        self.z0 = (n * (1.0 - E2) + alt_m) * sp
        self.r = (sp, cp, sl, cl)

    def __call__(self, north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m) of a point given in NED metres from the origin."""
        sp, cp, sl, cl = self.r
        x = self.x0 - sp * cl * north_m - sl * east_m - cp * cl * down_m
        y = self.y0 - sp * sl * north_m + cl * east_m - cp * sl * down_m
        z = self.z0 + cp * north_m - sp * down_m
        return ecef_to_geodetic(x, y, z)


def ecef_to_geodetic(x: float, y: float, z: float) -> tuple[float, float, float]:
    """WGS-84 (lat_deg, lon_deg, alt_m) of an ECEF point (Heikkinen 1982)."""
    p2 = x * x + y * y
    p = math.sqrt(p2)
    if p < 1e-9:  # on the polar axis
        return (90.0 if z >= 0 else -90.0), 0.0, abs(z) - B_M
    z2 = z * z
    f54 = 54.0 * B_M * B_M * z2
    g = p2 + (1.0 - E2) * z2 - E2 * (A_M * A_M - B_M * B_M)
    c = E2 * E2 * f54 * p2 / (g * g * g)
    s = (1.0 + c + math.sqrt(c * c + 2.0 * c)) ** (1.0 / 3.0)
    k = s + 1.0 + 1.0 / s
    pp = f54 / (3.0 * k * k * g * g)
    q = math.sqrt(1.0 + 2.0 * E2 * E2 * pp)
    r0 = -(pp * E2 * p) / (1.0 + q) + math.sqrt(
        max(0.0, 0.5 * A_M * A_M * (1.0 + 1.0 / q) - pp * (1.0 - E2) * z2 / (q * (1.0 + q)) - 0.5 * pp * p2))
    t = p - E2 * r0
    u = math.sqrt(t * t + z2)
    v = math.sqrt(t * t + (1.0 - E2) * z2)
    zc = B_M * B_M * z / (A_M * v)
    alt = u * (1.0 - B_M * B_M / (A_M * v))
    lat = math.degrees(math.atan((z + EP2 * zc) / p))
    lon = math.degrees(math.atan2(y, x))
    return lat, lon, alt
