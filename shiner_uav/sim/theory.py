"""Fig. 1 of the paper: the 1-D chain of eq. (5)-(8) by numerical integration.

The chain is x_{t+1} ~ N(x_t, sigma(x_t)^2) with sigma(x) = C1 (C2 + |x|)
(eq. 5; the darkest point is at 0). Its pdf f_{x_t} (eq. 8) has no closed form
for t >= 2, so it is propagated with the Chapman-Kolmogorov equation on a grid,
deterministically (no sampling):

* The grid is sinh-spaced, x = C2 sinh(u) with u uniform: cells are ~C2*h wide at
  0, where sigma = C1 C2 is smallest and the density peaks sharply once mass
  arrives there, and grow like |x| far out, where sigma grows like C1 |x|. So
  every cell is at most h/C1 local standard deviations wide (reported as
  ``max_cell_width_over_sigma``).
* The state at step t is a set of cells, each with its mass m_i and its centre of
  mass c_i. One step sends each cell's mass, as if concentrated at c_i, through
  the Gaussian kernel g_{c_i}: the mass a cell [a, b] receives is the exact
  Gaussian CDF difference, and its first moment is the exact truncated-Gaussian
  first moment, so each row of the transition matrix sums to one up to the
  Gaussian tails beyond the outermost edges, and the scheme conserves the mean
  (a discrete martingale) up to those tails.
* Tail accounting: the mass falling beyond the outer edges is summed and
  reported per step (``lost_mass``); it is not silently renormalised. The grid
  half-width is chosen so that it is provably small: if every step's normal
  draw satisfies |Z| <= k then |x_t| <= R_t with R_{t+1} = R_t + k C1 (C2 + R_t),
  and by the union bound the chain leaves [-R_T, R_T] with probability at most
  2 T Q(k); k is chosen to make that 1e-13.
* Cells with mass below 1e-300 are dropped as sources (their mass, at most
  cells * 1e-300, also counts as lost).

Reported quantities at each step t = 1..T are computed exactly from the step
t-1 mixture f_t(z) = sum_i m_i g_{c_i}(z): P(|x_t| < r) (``mass_within``),
the median of |x_t| (``median_abs``), the density on any set of points; and the
mean E[x_t] as the first moment of the mass kept on the grid (``mean``).
At t = 1 the source is the point x0, so f_1 is the closed-form Gaussian (eq. 6).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import brentq
from scipy.special import ndtr, ndtri

TAIL_BOUND = 1e-13  # union bound on the probability the chain leaves the grid
MIN_CELL_MASS = 1e-300
_BLOCK_ELEMENTS = 2_000_000  # sources x edges evaluated at once (memory bound ~50 MB)


@dataclass(frozen=True)
class ChainParams:
    """Eq. (5): x0 (start), c1 (dimensionless), c2 (same unit as x), steps T."""

    x0: float = 5.0
    c1: float = 1.0
    c2: float = 0.1
    steps: int = 3

    def __post_init__(self) -> None:
        for name in ("x0", "c1", "c2"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise ValueError(f"`{name}` must be finite, got {value}")
        if self.c1 <= 0:
            raise ValueError(f"`c1` must be > 0, got {self.c1}")
        if self.c2 <= 0:
            raise ValueError(f"`c2` must be > 0, got {self.c2}")
        if not 1 <= self.steps <= 100:
            raise ValueError(f"`steps` must be in 1..100, got {self.steps}")

    def sigma(self, x: np.ndarray) -> np.ndarray:
        """Eq. (5) standard deviation C1 (C2 + |x|) of the next step from x."""
        return self.c1 * (self.c2 + np.abs(x))


@dataclass
class ChainResult:
    """Per-step results of the grid propagation (index k is step t = k + 1)."""

    params: ChainParams
    edges: np.ndarray  # (n+1,) cell edges of the grid
    sources: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    """Mixture of step t-1 that generates f_t: (centres, masses) for t = 1..T."""
    lost_mass: list[float] = field(default_factory=list)
    """Mass that fell beyond the grid's outer edges (or was dropped) at each step."""
    grid_mass: list[float] = field(default_factory=list)
    """Total mass on the grid after each step."""
    grid_mean: list[float] = field(default_factory=list)
    """First moment of the mass on the grid after each step: E[x_t] (minus the lost tails)."""

    @property
    def steps(self) -> int:
        return len(self.sources)

    def density(self, t: int, z: np.ndarray) -> np.ndarray:
        """f_{x_t}(z), eq. (8), for t in 1..T at the points z."""
        centres, masses = self.sources[t - 1]
        z = np.asarray(z, dtype=float)
        flat = z.ravel()
        out = np.zeros_like(flat)
        sig = self.params.sigma(centres)
        block = max(1, _BLOCK_ELEMENTS // max(1, flat.size))
        for lo in range(0, centres.size, block):
            c, m, s = centres[lo : lo + block], masses[lo : lo + block], sig[lo : lo + block]
            u = (flat[None, :] - c[:, None]) / s[:, None]
            out += (m / s) @ np.exp(-0.5 * u * u)
        return (out / math.sqrt(2.0 * math.pi)).reshape(z.shape)

    def abs_cdf(self, t: int, radius: float) -> float:
        """P(|x_t| < radius) for t in 1..T (exact for the step t-1 mixture)."""
        if radius <= 0:
            return 0.0
        centres, masses = self.sources[t - 1]
        sig = self.params.sigma(centres)
        inside = ndtr((radius - centres) / sig) - ndtr((-radius - centres) / sig)
        return float(masses @ inside)

    def median_abs(self, t: int) -> float:
        """The median of |x_t|: the radius r with P(|x_t| < r) = 1/2."""
        lo, hi = 0.0, self.params.c1 * self.params.c2
        while self.abs_cdf(t, hi) < 0.5:  # bracket by factors of 4 (the grid can span 1e90)
            lo, hi = hi, 4.0 * hi
            if not math.isfinite(hi):
                return math.inf  # more than half of the mass was lost beyond the grid
        return float(brentq(lambda r: self.abs_cdf(t, r) - 0.5, lo, hi, xtol=1e-14, rtol=1e-12))

    def mean(self, t: int) -> float:
        """E[x_t] over the mass kept on the grid, t in 1..T."""
        return self.grid_mean[t - 1]

    def max_cell_width_over_sigma(self) -> float:
        """Largest cell width in units of the local sigma at the cell's centre."""
        widths = np.diff(self.edges)
        mids = 0.5 * (self.edges[1:] + self.edges[:-1])
        return float(np.max(widths / self.params.sigma(mids)))


def grid_half_width(params: ChainParams, tail_bound: float = TAIL_BOUND) -> float:
    """R_T with R_0 = |x0| and R_{t+1} = R_t + k C1 (C2 + R_t), 2 T Q(k) = tail_bound."""
    k = float(-ndtri(tail_bound / (2.0 * params.steps)))
    radius = abs(params.x0)
    for _ in range(params.steps):
        radius += k * params.c1 * (params.c2 + radius)
    return radius


def default_grid_cells(params: ChainParams, half_width: float) -> int:
    """Cells so that each is at most C1/8 sigma wide: h = 2U/n <= C1/8; 2001..8001, odd."""
    u_max = math.asinh(half_width / params.c2)
    n = math.ceil(2.0 * u_max / (params.c1 / 8.0))
    n = min(max(n, 2001), 8001)
    return n | 1


def sinh_edges(params: ChainParams, cells: int, half_width: float) -> np.ndarray:
    """Cell edges x = C2 sinh(u), u uniform on [-U, U], U = asinh(half_width / C2)."""
    u_max = math.asinh(half_width / params.c2)
    u = np.linspace(-u_max, u_max, cells + 1)
    u = 0.5 * (u - u[::-1])  # exactly symmetric about 0
    return params.c2 * np.sinh(u)


def _signed_tail(z: np.ndarray) -> np.ndarray:
    """G(z) = Phi(z) for z <= 0 and Phi(z) - 1 = -Q(z) for z > 0 (no cancellation)."""
    tail = ndtr(-np.abs(z))
    return np.where(z > 0.0, -tail, tail)


def _step(
    params: ChainParams, edges: np.ndarray, centres: np.ndarray, masses: np.ndarray
) -> tuple[np.ndarray, np.ndarray, float]:
    """One Chapman-Kolmogorov step: (cell masses, cell first moments, mass beyond the edges).

    For a source at c with sigma s and a cell [a, b]:
      mass   = Phi(b') - Phi(a')                        with a' = (a - c)/s, b' = (b - c)/s
      moment = c (Phi(b') - Phi(a')) - s (phi(b') - phi(a'))
    Phi differences use G (above) plus 1 for the cell holding c, so tiny tail cells
    keep their relative precision.
    """
    sig = params.sigma(centres)
    n_edges = edges.size
    acc_g = np.zeros(n_edges)  # sum_j m_j G(z_ji)
    acc_cg = np.zeros(n_edges)  # sum_j m_j c_j G(z_ji)
    acc_sphi = np.zeros(n_edges)  # sum_j m_j s_j phi(z_ji)
    block = max(1, _BLOCK_ELEMENTS // n_edges)
    for lo in range(0, centres.size, block):
        c, m, s = centres[lo : lo + block], masses[lo : lo + block], sig[lo : lo + block]
        z = (edges[None, :] - c[:, None]) / s[:, None]
        g = _signed_tail(z)
        acc_g += m @ g
        acc_cg += (m * c) @ g
        acc_sphi += (m * s) @ np.exp(-0.5 * z * z)
    acc_sphi /= math.sqrt(2.0 * math.pi)
    own = np.searchsorted(edges, centres, side="right") - 1  # cell holding each source
    if own.min() < 0 or own.max() >= n_edges - 1:
        raise RuntimeError("a source lies outside the grid")  # cannot happen: sources are cells
    cells = n_edges - 1
    cell_mass = np.diff(acc_g) + np.bincount(own, weights=masses, minlength=cells)
    cell_moment = (
        np.diff(acc_cg) + np.bincount(own, weights=masses * centres, minlength=cells)
    ) - np.diff(acc_sphi)
    beyond = float(acc_g[0] - acc_g[-1])  # left tail Phi(z_0) + right tail Q(z_n)
    return np.maximum(cell_mass, 0.0), cell_moment, beyond


def propagate(params: ChainParams, cells: int | None = None) -> ChainResult:
    """Propagate the chain of eq. (5) from x0 for params.steps steps on a sinh grid."""
    half_width = grid_half_width(params)
    if not half_width < 1e250:
        raise ValueError(
            f"the chain can spread to {half_width:.3g} within {params.steps} steps, too wide for a grid: "
            "lower c1, x0 or steps"
        )
    if cells is None:
        cells = default_grid_cells(params, half_width)
    edges = sinh_edges(params, cells, half_width)
    result = ChainResult(params=params, edges=edges)
    centres = np.array([params.x0], dtype=float)
    masses = np.array([1.0])
    for _ in range(params.steps):
        result.sources.append((centres, masses))
        cell_mass, cell_moment, beyond = _step(params, edges, centres, masses)
        keep = cell_mass > MIN_CELL_MASS
        dropped = float(cell_mass[~keep].sum())
        lo_edge, hi_edge = edges[:-1][keep], edges[1:][keep]
        masses = cell_mass[keep]
        centres = np.clip(cell_moment[keep] / masses, lo_edge, hi_edge)
        # Keep the clipped centres inside their own cells (right edge is exclusive).
        centres = np.minimum(centres, np.nextafter(hi_edge, lo_edge))
        result.lost_mass.append(beyond + dropped)
        result.grid_mass.append(float(masses.sum()))
        result.grid_mean.append(float(masses @ centres))
    return result


def summary(result: ChainResult, radius: float) -> dict:
    """The JSON-ready table: t, mass_within (P(|x_t| < radius)), mean, median_abs, lost mass."""
    steps = range(1, result.steps + 1)
    return {
        "x0": result.params.x0,
        "c1": result.params.c1,
        "c2": result.params.c2,
        "radius": radius,
        "t": list(steps),
        "mass_within": [result.abs_cdf(t, radius) for t in steps],
        "mean": [result.mean(t) for t in steps],
        "median_abs": [result.median_abs(t) for t in steps],
        "lost_mass": result.lost_mass,
        "grid_mass": result.grid_mass,
        "grid": {
            "cells": int(result.edges.size - 1),
            "half_width": float(result.edges[-1]),
            "spacing": "sinh",
            "max_cell_width_over_sigma": result.max_cell_width_over_sigma(),
        },
    }


def plot_densities(result: ChainResult, path: str, radius: float | None = None) -> None:
    """Write Fig. 1 as a PNG: f_{x_t} for t = 1..T, full view and a zoom near 0."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = result.params
    s0 = float(p.sigma(np.array(p.x0)))
    lo, hi = min(-2.0, p.x0 - 3.0 * s0), max(2.0, p.x0 + 3.0 * s0)
    near = 10.0 * p.c1 * p.c2 + (radius or 0.0)
    # Dense near 0 so the sharp peak (width ~ C1 C2) is drawn, plus the wide view.
    z = np.unique(np.concatenate([np.linspace(lo, hi, 3000), np.linspace(-near, near, 2000)]))
    fig, (ax_full, ax_zoom) = plt.subplots(1, 2, figsize=(11, 4.2))
    for t in range(1, result.steps + 1):
        f = result.density(t, z)
        ax_full.plot(z, f, label=f"t = {t}")
        ax_zoom.plot(z, f, label=f"t = {t}")
    for ax in (ax_full, ax_zoom):
        ax.set_xlabel("z")
        ax.set_ylabel(r"$f_{x_t}(z)$")
        ax.grid(alpha=0.3)
        if radius:
            for edge in (-radius, radius):
                ax.axvline(edge, color="grey", lw=0.8, ls=":")
    ax_full.set_xlim(lo, hi)
    ax_zoom.set_xlim(-near, near)
    ax_zoom.set_title("near the darkest point")
    ax_full.set_title(f"$x_0$ = {p.x0:g}, $C_1$ = {p.c1:g}, $C_2$ = {p.c2:g}")
    ax_full.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
