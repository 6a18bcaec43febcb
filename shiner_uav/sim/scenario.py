"""Simulator scenarios (configs/scenarios/*.toml): who starts where, in which field, with which rule."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from shiner_uav.config import decode, load_toml
from shiner_uav.core.fields import Field
from shiner_uav.field_files import field_from_config
from shiner_uav.core.params import RuleParams


class UniformBox(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Agents start uniformly at random in [north_m[0], north_m[1]] x [east_m[0], east_m[1]]."""

    north_m: tuple[float, float]
    east_m: tuple[float, float]

    def __post_init__(self) -> None:
        for name in ("north_m", "east_m"):
            lo, hi = getattr(self, name)
            if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
                raise ValueError(f"`{name}` must be two finite numbers, low < high, got {(lo, hi)}")

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """(n, 2) start positions (north_m, east_m)."""
        low = np.array([self.north_m[0], self.east_m[0]])
        high = np.array([self.north_m[1], self.east_m[1]])
        return rng.uniform(low, high, size=(n, 2))


class ScenarioFile(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The TOML layout of a scenario; `field` is decoded by core.fields."""

    agents: int
    steps: int
    init: UniformBox
    rule: RuleParams
    field: dict[str, Any]
    seeds: int = 10
    radii_m: tuple[float, ...] = ()
    description: str = ""

    def __post_init__(self) -> None:
        for name in ("agents", "steps", "seeds"):
            if getattr(self, name) < 1:
                raise ValueError(f"`{name}` must be >= 1, got {getattr(self, name)}")
        for r in self.radii_m:
            if not (np.isfinite(r) and r > 0):
                raise ValueError(f"`radii_m` must be positive, got {r}")


class Scenario(msgspec.Struct, frozen=True, kw_only=True):
    """A loaded scenario: the file's settings plus its parsed field."""

    name: str
    spec: ScenarioFile
    field: Field

    @property
    def rule(self) -> RuleParams:
        return self.spec.rule


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load configs/scenarios/NAME.toml or a path; ConfigError naming the bad key."""
    table, path = load_toml(name_or_path, "scenarios")
    spec = decode(table, ScenarioFile, str(path))
    field = field_from_config(spec.field, where=f"{path}: [field]", base_dir=path.parent)
    return Scenario(name=path.stem, spec=spec, field=field)
