"""Figures of simulator runs: Fig. 2's four panels and convergence curves (matplotlib, Agg)."""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_fig2(panels: Mapping[str, np.ndarray], darkest_ne_m: np.ndarray, extent_m: float, path: Path) -> Path:
    """One scatter panel per (title -> (N, 2) positions), the darkest point marked; east is x, north is y."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(panels), figsize=(4 * len(panels), 4.2), squeeze=False)
    for ax, (title, positions) in zip(axes[0], panels.items()):
        ax.scatter(positions[:, 1], positions[:, 0], s=8, color="tab:blue")
        ax.plot(darkest_ne_m[1], darkest_ne_m[0], marker="*", color="black", markersize=14, linestyle="none")
        ax.set_xlim(-extent_m, extent_m)
        ax.set_ylim(-extent_m, extent_m)
        ax.set_aspect("equal")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("east")
        ax.set_ylabel("north")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_convergence(summaries: Mapping[str, dict], radius: str, path: Path) -> Path:
    """Median distance and fraction within `radius` against step: mean line, min-max band per factor set."""
    plt = _pyplot()
    fig, (ax_d, ax_f) = plt.subplots(1, 2, figsize=(10, 4))
    for label, summary in summaries.items():
        steps = summary["series"]["step"]
        for ax, series in ((ax_d, summary["series"]["median_distance"]), (ax_f, summary["series"]["fraction_within"][radius])):
            (line,) = ax.plot(steps, series["mean"], label=label)
            ax.fill_between(steps, series["min"], series["max"], color=line.get_color(), alpha=0.2)
    ax_d.set_xlabel("step")
    ax_d.set_ylabel("median distance to the darkest point")
    ax_f.set_xlabel("step")
    ax_f.set_ylabel(f"fraction within {radius}")
    ax_f.set_ylim(0, 1)
    ax_d.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
