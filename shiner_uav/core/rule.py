"""The golden shiner rule, eq. (2)-(4), vectorised over agents.

One function, `shiner_step`, serves the simulator (all N agents at once) and
the live agent (N = 1 with the neighbours it heard), so what is simulated is
what flies.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shiner_uav.core.params import RuleParams


@dataclass(frozen=True)
class Noise:
    """Standard normal draws for one step of N agents.

    speed    (N, 2): the step length is sigma * |speed|, so U ~ sigma * chi(2)
    heading  (N, 2): Z = heading[:, 0] + j heading[:, 1] ~ CN(0, 1) in eq. (4)
    """

    speed: np.ndarray
    heading: np.ndarray

    def __post_init__(self) -> None:
        if self.speed.shape != self.heading.shape or self.speed.ndim != 2 or self.speed.shape[1] != 2:
            raise ValueError(f"noise arrays must both be (N, 2), got {self.speed.shape} and {self.heading.shape}")


def draw_noise(rng: np.random.Generator, n: int) -> Noise:
    """Draw one step's noise for n agents: speed first, then heading."""
    speed = rng.standard_normal((n, 2))
    heading = rng.standard_normal((n, 2))
    return Noise(speed=speed, heading=heading)


def hammer(offset_m: np.ndarray, spacing_m: float) -> np.ndarray:
    """The hammer function of eq. (4) on (K, 2) offsets: (|z| - s) * z / |z|.

    Shrinks each offset by s, or reverses it when it is shorter than s. An
    offset of exactly zero has no direction, so it maps to zero: a neighbour at
    the agent's very position adds nothing to the sum (it still counts in
    card(N_i)), rather than a NaN or a push in an arbitrary fixed direction.
    """
    offset_m = np.asarray(offset_m, dtype=float)
    return offset_m * _hammer_scale(offset_m[:, 0], offset_m[:, 1], spacing_m)[:, None]


def _hammer_scale(north_m: np.ndarray, east_m: np.ndarray, spacing_m: float) -> np.ndarray:
    """(|z| - s) / |z| per offset, 0 where |z| = 0 (sqrt of squares: np.hypot is ~8x slower)."""
    length = np.sqrt(north_m * north_m + east_m * east_m)
    return np.divide(length - spacing_m, length, out=np.zeros_like(length), where=length > 0.0)


def speed_sigma_m(brightness: np.ndarray, params: RuleParams) -> np.ndarray:
    """sigma of eq. (3) in metres per step: c1 * (c2 + b), or the constant when environment is off."""
    brightness = np.asarray(brightness, dtype=float)
    if params.environment:
        return params.c1 * (params.c2_m + brightness)
    return np.full(brightness.shape, params.sigma_const_m)


def social_pull(n_agents: int, owner: np.ndarray, offset_m: np.ndarray, spacing_m: float) -> np.ndarray:
    """(N, 2) mean of hammer(offset) over each agent's neighbours; zero for agents with none."""
    total = np.zeros((n_agents, 2))
    if len(owner) == 0:
        return total
    north, east = offset_m[:, 0], offset_m[:, 1]
    scale = _hammer_scale(north, east, spacing_m)  # hammer(offset_m), one column at a time
    total[:, 0] = np.bincount(owner, weights=north * scale, minlength=n_agents)
    total[:, 1] = np.bincount(owner, weights=east * scale, minlength=n_agents)
    count = np.bincount(owner, minlength=n_agents)
    has = count > 0
    total[has] /= count[has, None]
    return total


def heading_rad(pull: np.ndarray, weight: float, noise: Noise) -> np.ndarray:
    """V of eq. (4): angle(w * mean hammer + Z), in radians from north towards east."""
    z = weight * pull + noise.heading
    return np.arctan2(z[:, 1], z[:, 0])


def shiner_step(
    brightness: np.ndarray,
    owner: np.ndarray,
    offset_m: np.ndarray,
    params: RuleParams,
    noise: Noise,
) -> np.ndarray:
    """One step of eq. (2) for N agents: (N, 2) displacement (north_m, east_m).

    brightness  (N,) sensed brightness at each agent, in the field's units
    owner       (K,) index of the agent each neighbour pair belongs to
    offset_m    (K, 2) neighbour position minus the owner's (north, east), |offset| <= r
    noise       this step's draws for the N agents (see draw_noise)
    """
    brightness = np.asarray(brightness, dtype=float).reshape(-1)
    n = brightness.shape[0]
    if noise.speed.shape[0] != n:
        raise ValueError(f"noise is for {noise.speed.shape[0]} agents, brightness for {n}")
    owner = np.asarray(owner, dtype=np.intp).reshape(-1)
    offset_m = np.asarray(offset_m, dtype=float).reshape(-1, 2)
    sx, sy = noise.speed[:, 0], noise.speed[:, 1]
    step_m = speed_sigma_m(brightness, params) * np.sqrt(sx * sx + sy * sy)
    weight = params.effective_weight
    if weight > 0.0:
        pull = social_pull(n, owner, offset_m, params.spacing_m)
    else:
        pull = np.zeros((n, 2))
    angle = heading_rad(pull, weight, noise)
    return np.stack((step_m * np.cos(angle), step_m * np.sin(angle)), axis=1)
