"""The agent's per-step maths: pure functions, no I/O, no clock.

Own position in the swarm frame, sensor value -> brightness, the neighbours within r,
the core rule with N = 1, and the safety shaping of the velocity setpoint (speed and
acceleration limits, fence, altitude layer). NED throughout (north, east, down).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shiner_uav.agent.config import FenceConfig, LayerConfig, LimitsConfig, SensorConfig
from shiner_uav.core.geodesy import GeoPoint, geodetic_to_ned
from shiner_uav.core.neighbours import within_radius
from shiner_uav.core.params import RuleParams
from shiner_uav.core.rule import Noise, shiner_step


def own_ned_m(lat_deg: float, lon_deg: float, alt_amsl_m: float, ref: GeoPoint) -> tuple[float, float, float]:
    """(north_m, east_m, down_m) of the vehicle in the swarm frame (from GLOBAL_POSITION_INT)."""
    n, e, d = geodetic_to_ned(lat_deg, lon_deg, alt_amsl_m, ref)
    return float(n), float(e), float(d)


class BrightnessMap:
    """Sensor value -> brightness: gain * value + offset, or interpolation in a table."""

    def __init__(self, cfg: SensorConfig) -> None:
        self.gain = cfg.gain
        self.offset = cfg.offset
        if cfg.table:
            table = np.asarray(cfg.table, dtype=float)
            self.table_x: np.ndarray | None = table[:, 0]
            self.table_y: np.ndarray | None = table[:, 1]
        else:
            self.table_x = self.table_y = None

    def __call__(self, value: float) -> float:
        if self.table_x is not None and self.table_y is not None:
            return float(np.interp(value, self.table_x, self.table_y))
        return self.gain * float(value) + self.offset


def rule_displacement(
    own_ne_m: np.ndarray,
    brightness: float,
    neighbours_ne_m: np.ndarray,
    params: RuleParams,
    noise: Noise,
) -> tuple[np.ndarray, np.ndarray]:
    """One step of the core rule for this agent alone (N = 1).

    neighbours_ne_m (K, 2) are fresh neighbours' positions; those within params.radius_m are
    used. Returns (displacement_m (2,), used mask (K,)).
    """
    own = np.asarray(own_ne_m, dtype=float).reshape(2)
    others = np.asarray(neighbours_ne_m, dtype=float).reshape(-1, 2)
    used = within_radius(own, others, params.radius_m) if len(others) else np.zeros(0, dtype=bool)
    offsets = others[used] - own
    owner = np.zeros(len(offsets), dtype=np.intp)
    disp = shiner_step(np.array([brightness], dtype=float), owner, offsets, params, noise)
    return disp[0], used


def layer_vertical_mps(down_m: float, target_down_m: float, limits: LimitsConfig) -> float:
    """Vertical (down-positive) velocity of the altitude-layer P controller, clamped."""
    vd = limits.vertical_gain_per_s * (target_down_m - down_m)
    return float(np.clip(vd, -limits.vertical_speed_max_mps, limits.vertical_speed_max_mps))


def limit_horizontal(v_ne: np.ndarray, prev_v_ne: np.ndarray, dt_s: float, limits: LimitsConfig) -> np.ndarray:
    """Clamp a horizontal velocity to the speed limit and its change to accel_max * dt."""
    v = np.asarray(v_ne, dtype=float).reshape(2).copy()
    prev = np.asarray(prev_v_ne, dtype=float).reshape(2)
    dv = v - prev
    max_dv = limits.accel_max_mps2 * dt_s
    dv_norm = float(np.hypot(*dv))
    if dv_norm > max_dv:
        v = prev + dv * (max_dv / dv_norm)
    speed = float(np.hypot(*v))
    if speed > limits.speed_max_mps:
        v *= limits.speed_max_mps / speed
    return v


class Fence:
    """A horizontal fence in the swarm frame; `shape` keeps velocity setpoints inside it."""

    def __init__(self, cfg: FenceConfig) -> None:
        self.kind = cfg.kind
        self.margin_m = cfg.margin_m
        self.center = np.asarray(cfg.center_ne_m, dtype=float)
        self.radius_m = cfg.radius_m
        self.vertices = np.asarray(cfg.vertices_ne_m, dtype=float).reshape(-1, 2)

    def inside(self, p_ne: np.ndarray) -> bool:
        """Whether a point is inside the fence shrunk by the margin."""
        if self.kind == "none":
            return True
        return self.depth_m(p_ne) >= self.margin_m - 1e-9

    def depth_m(self, p_ne: np.ndarray) -> float:
        """Signed distance inside the boundary (negative outside)."""
        p = np.asarray(p_ne, dtype=float).reshape(2)
        if self.kind == "circle":
            return float(self.radius_m - np.hypot(*(p - self.center)))
        if self.kind == "polygon":
            dist = self._edge_distance(p)[0]
            return dist if _point_in_polygon(p, self.vertices) else -dist
        return float("inf")

    def inward_normal(self, p_ne: np.ndarray) -> np.ndarray:
        """Unit vector from the nearest boundary point pointing into the fence."""
        p = np.asarray(p_ne, dtype=float).reshape(2)
        if self.kind == "circle":
            d = self.center - p
            n = float(np.hypot(*d))
            return d / n if n > 0 else np.array([1.0, 0.0])
        _, nearest = self._edge_distance(p)
        d = nearest - p
        n = float(np.hypot(*d))
        if n == 0:
            centroid = self.vertices.mean(axis=0)
            d, n = centroid - p, float(np.hypot(*(centroid - p)))
        normal = d / n if n > 0 else np.array([1.0, 0.0])
        return normal if not _point_in_polygon(p, self.vertices) else -normal

    def _edge_distance(self, p: np.ndarray) -> tuple[float, np.ndarray]:
        a = self.vertices
        b = np.roll(self.vertices, -1, axis=0)
        ab = b - a
        denom = (ab**2).sum(axis=1)
        t = np.clip(((p - a) * ab).sum(axis=1) / np.where(denom > 0, denom, 1.0), 0.0, 1.0)
        proj = a + t[:, None] * ab
        dist = np.hypot(*(proj - p).T)
        k = int(np.argmin(dist))
        return float(dist[k]), proj[k]

    def shape(self, p_ne: np.ndarray, v_ne: np.ndarray, dt_s: float, speed_max_mps: float) -> np.ndarray:
        """Velocity kept inside: unchanged if p + v*dt stays in; else slide along the boundary,
        and brake if sliding still leaves; outside already: head back in at up to speed_max."""
        v = np.asarray(v_ne, dtype=float).reshape(2).copy()
        if self.kind == "none":
            return v
        p = np.asarray(p_ne, dtype=float).reshape(2)
        if not self.inside(p):
            inward = self.inward_normal(p)
            gap = self.margin_m - self.depth_m(p)
            return inward * min(speed_max_mps, gap / dt_s)
        if self.inside(p + v * dt_s):
            return v
        inward = self.inward_normal(p + v * dt_s)
        outward_part = float(np.dot(v, -inward))
        if outward_part > 0:
            v = v + outward_part * inward  # slide: drop the outward component
        if self.inside(p + v * dt_s):
            return v
        lo, hi = 0.0, 1.0  # brake: the largest fraction of the slide that stays inside
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            if self.inside(p + mid * v * dt_s):
                lo = mid
            else:
                hi = mid
        return v * lo


def _point_in_polygon(p: np.ndarray, vertices: np.ndarray) -> bool:
    """Even-odd rule (ray casting) for a (2,) point in an (M, 2) polygon."""
    x, y = float(p[0]), float(p[1])
    a = vertices
    b = np.roll(vertices, -1, axis=0)
    crosses = (a[:, 1] > y) != (b[:, 1] > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_at = a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    return bool(np.count_nonzero(crosses & (x < x_at)) % 2 == 1)


@dataclass(frozen=True)
class StepResult:
    """What one step decided: the rule's displacement and the shaped NED velocity setpoint."""

    displacement_ne_m: np.ndarray  # (2,) from the core rule, before shaping
    velocity_ned_mps: tuple[float, float, float]  # what is sent
    used_mask: np.ndarray  # (K,) which offered neighbours were within r


def step_setpoint(
    own_ned: tuple[float, float, float],
    brightness: float,
    neighbours_ne_m: np.ndarray,
    params: RuleParams,
    noise: Noise,
    dt_s: float,
    prev_v_ne: np.ndarray,
    target_down_m: float,
    limits: LimitsConfig,
    fence: Fence,
) -> StepResult:
    """Rule -> displacement -> velocity = displacement / dt, limited, fenced, plus the layer's vertical."""
    own_ne = np.array(own_ned[:2], dtype=float)
    disp, used = rule_displacement(own_ne, brightness, neighbours_ne_m, params, noise)
    v_ne = limit_horizontal(disp / dt_s, prev_v_ne, dt_s, limits)
    v_ne = fence.shape(own_ne, v_ne, dt_s, limits.speed_max_mps)
    vd = layer_vertical_mps(own_ned[2], target_down_m, limits)
    return StepResult(disp, (float(v_ne[0]), float(v_ne[1]), vd), used)


def target_down_m(layer: LayerConfig, sysid: int, home_down_m: float) -> float:
    """Down coordinate (swarm frame) of this vehicle's altitude layer above its home."""
    return home_down_m - layer.altitude_m(sysid)
