"""Hard limits, checked before the agent takes control: each refusal is one line naming the number.

- the sysid's altitude layer must not be above the ceiling (m above home);
- the vehicle must be within max_distance_m of the reference point;
- the vehicle must be inside the fence (a vehicle found outside refuses to fly rather than being
  sent back in at full speed).
Pure: a vehicle state, a reference point and the config in; a reason (or None) out.
"""

from __future__ import annotations

import math

import numpy as np

from shiner_uav.agent.config import BARO_DRIFT_M, AgentConfig
from shiner_uav.agent.controller import Fence, own_ned_m
from shiner_uav.core.geodesy import GeoPoint
from shiner_uav.link.base import VehicleState


def distance_text(metres: float) -> str:
    """"850 m", "12.4 km", "3,300 km"."""
    if metres < 10_000:
        return f"{metres:,.0f} m"
    if metres < 100_000:
        return f"{metres / 1000:,.1f} km"
    return f"{metres / 1000:,.0f} km"


def ceiling_problem(cfg: AgentConfig, sysid: int) -> str | None:
    """Why this sysid may not fly at its layer (above the ceiling), or None."""
    alt = cfg.layer.altitude_m(sysid)
    ceiling = cfg.hard_limits.ceiling_m
    if alt > ceiling:
        return (f"sysid {sysid}'s altitude layer ({alt:g} m above home) is above the ceiling "
                f"hard_limits.ceiling_m = {ceiling:g} m (layer: base_m + spacing_m * ((sysid - 1) % count))")
    return None


def layer_warning(cfg: AgentConfig) -> str | None:
    """A warning when the layers are closer than two barometers can disagree, or None."""
    layer = cfg.layer
    if layer.count != 1 and layer.spacing_m < 2 * BARO_DRIFT_M:
        return (f"altitude layers {layer.spacing_m:g} m apart are not separation: real barometers drift by "
                f"~{BARO_DRIFT_M:g} m each on the ground; use layer.spacing_m >= {2 * BARO_DRIFT_M + 1:g}")
    return None


def home_reference(v: VehicleState) -> GeoPoint | None:
    """The vehicle's home (its position now, at the altitude of home) as a reference point."""
    if not all(map(math.isfinite, (v.lat_deg, v.lon_deg, v.alt_amsl_m))):
        return None
    rel = v.relative_alt_m if math.isfinite(v.relative_alt_m) else 0.0
    return GeoPoint(lat_deg=v.lat_deg, lon_deg=v.lon_deg, alt_m=v.alt_amsl_m - rel)


def position_problem(v: VehicleState, reference: GeoPoint | None, cfg: AgentConfig) -> str | None:
    """Why the vehicle may not take control where it is (distance, fence), or None."""
    if reference is None:
        return "no reference point: set [reference] in the agent config or send one with the operator's go"
    if not all(map(math.isfinite, (v.lat_deg, v.lon_deg, v.alt_amsl_m))):
        return "no position to check the hard limits against"
    north, east, _ = own_ned_m(v.lat_deg, v.lon_deg, v.alt_amsl_m, reference)
    distance = math.hypot(north, east)
    limit = cfg.hard_limits.max_distance_m
    if not math.isfinite(distance) or distance > limit:
        return (f"{distance_text(distance)} from the reference point ({reference.lat_deg:.6f}, "
                f"{reference.lon_deg:.6f}); hard_limits.max_distance_m = {limit:g} m")
    fence = Fence(cfg.fence)
    here = np.array([north, east])
    if not fence.inside(here):
        outside = fence.margin_m - fence.depth_m(here)
        return (f"outside the fence ({cfg.fence.kind}) by {outside:.1f} m at ({north:.1f}, {east:.1f}) m "
                "from the reference: refusing to fly back in")
    return None
