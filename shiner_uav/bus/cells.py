"""The spatial partition of state keys (issue 12): which cell a drone publishes in, which
cells it listens to. Pure (no I/O, no clock).

A drone at (north_m, east_m) in the shared swarm frame publishes on cell
(floor(north_m / cell_m), floor(east_m / cell_m)) (``keyexpr.cell_state_key``). A receiver
needs every cell that intersects the square of half-side r (its neighbour radius) around
itself: every point within r (a disc) lies in that square, and a cell holding such a point
intersects it. It subscribes to the square of half-side ``r + margin_m``, where margin_m is
how far it may move between two position updates plus how far it moves while a new
subscription propagates (speed_max * (update period + declaration latency)); it keeps a
cell until the cell leaves the square of half-side ``r + margin_m + hysteresis_m``, so a
drone hovering on a border does not declare and undeclare the same cells again and again.

With cell_m = r (and margin + hysteresis < r / 2) the square spans 3 or 4 cells a side (9 to
16 subscriptions): each receiver hears the drones of at most (4 cell_m)^2 = 16 r^2, against
pi r^2 of true neighbours, where all-to-all it hears the whole swarm. cell_m < r is refused: more subscriptions for
the same traffic bound, and r <= cell_m keeps a true neighbour in an adjacent cell at most.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable

from shiner_uav.bus.keyexpr import MAX_CELL_INDEX

Cell = tuple[int, int]

_PAD_M = 1e-6
"""Widens every square by a micrometre, so rounding of (north - h) / cell_m never drops a
cell that a neighbour at exactly distance r lies in."""


@dataclass(frozen=True)
class CellGrid:
    """Cell size and the subscription square (metres; see the module docstring).

    `cell_m` >= `radius_m` > 0 (the neighbour radius of the rule); `margin_m` >= 0;
    `hysteresis_m` >= 0 (None: a tenth of a cell). ValueError naming the field otherwise.
    """

    cell_m: float
    radius_m: float
    margin_m: float = 0.0
    hysteresis_m: float | None = None

    def __post_init__(self) -> None:
        for name in ("cell_m", "radius_m", "margin_m", "hysteresis_m"):
            value = getattr(self, name)
            if value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"cell grid: {name} must be a finite number of metres, got {value!r}")
        if not self.radius_m > 0:
            raise ValueError(f"cell grid: radius_m must be > 0, got {self.radius_m}")
        if self.cell_m < self.radius_m:
            raise ValueError(f"cell grid: cell_m ({self.cell_m} m) must be >= the neighbour radius "
                             f"radius_m ({self.radius_m} m)")
        if self.margin_m < 0:
            raise ValueError(f"cell grid: margin_m must be >= 0, got {self.margin_m}")
        if self.hysteresis_m is None:
            object.__setattr__(self, "hysteresis_m", 0.1 * float(self.cell_m))
        elif self.hysteresis_m < 0:
            raise ValueError(f"cell grid: hysteresis_m must be >= 0, got {self.hysteresis_m}")
        object.__setattr__(self, "cell_m", float(self.cell_m))
        object.__setattr__(self, "radius_m", float(self.radius_m))
        object.__setattr__(self, "margin_m", float(self.margin_m))
        object.__setattr__(self, "hysteresis_m", float(self.hysteresis_m))  # type: ignore[arg-type]

    @property
    def max_range_m(self) -> float:
        """Largest |north_m| or |east_m| whose cell index stays within keyexpr.MAX_CELL_INDEX."""
        return MAX_CELL_INDEX * self.cell_m

    def _index(self, value_m: float) -> int:
        return math.floor(value_m / self.cell_m)

    def cell_of(self, north_m: float, east_m: float) -> Cell:
        """The cell (i, j) of a position; ValueError if it is not finite or too far out."""
        self._check(north_m, east_m)
        return self._index(north_m), self._index(east_m)

    def cells_around(self, north_m: float, east_m: float, half_side_m: float) -> frozenset[Cell]:
        """Every cell that intersects the square of half-side `half_side_m` centred on the position."""
        self._check(north_m, east_m)
        h = half_side_m + _PAD_M
        i0, i1 = self._index(north_m - h), self._index(north_m + h)
        j0, j1 = self._index(east_m - h), self._index(east_m + h)
        return frozenset((i, j) for i in range(i0, i1 + 1) for j in range(j0, j1 + 1)
                         if abs(i) <= MAX_CELL_INDEX and abs(j) <= MAX_CELL_INDEX)

    def needed(self, north_m: float, east_m: float) -> frozenset[Cell]:
        """The cells a receiver at this position must listen to (half-side r + margin)."""
        return self.cells_around(north_m, east_m, self.radius_m + self.margin_m)

    def kept(self, north_m: float, east_m: float) -> frozenset[Cell]:
        """The cells a receiver at this position may keep listening to (plus the hysteresis)."""
        hysteresis_m: float = self.hysteresis_m  # type: ignore[assignment]
        return self.cells_around(north_m, east_m, self.radius_m + self.margin_m + hysteresis_m)

    def _check(self, north_m: float, east_m: float) -> None:
        for name, value in (("north_m", north_m), ("east_m", east_m)):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"position {name}={value!r} is not a finite number of metres")
            if abs(value) > self.max_range_m:
                raise ValueError(f"position {name}={value} m is beyond the cell grid (+-{self.max_range_m:g} m)")


def cell_grid(cell_m: float, radius_m: float, margin_m: float = 0.0,
              hysteresis_m: float | None = None) -> CellGrid | None:
    """The CellGrid for a config's `cell_m` (0: None, today's all-to-all ``state/<sysid>``)."""
    if cell_m == 0:
        return None
    return CellGrid(cell_m, radius_m, margin_m, hysteresis_m)


class CellSubscriptions:
    """The set of cells one receiver listens to, moved with hysteresis.

    `plan(north_m, east_m)` returns (declare, undeclare): the cells to add (sorted) and to
    drop (sorted) so that needed(position) <= cells <= kept(position). The caller declares
    first, then undeclares (no gap), then `commit`s what it really declared.
    """

    def __init__(self, grid: CellGrid) -> None:
        self.grid = grid
        self.cells: frozenset[Cell] = frozenset()

    def plan(self, north_m: float, east_m: float) -> tuple[list[Cell], list[Cell]]:
        need = self.grid.needed(north_m, east_m)
        keep = self.grid.kept(north_m, east_m)
        target = (self.cells & keep) | need
        return sorted(target - self.cells), sorted(self.cells - target)

    def commit(self, declared: Iterable[Cell], undeclared: Iterable[Cell]) -> None:
        self.cells = (self.cells - frozenset(undeclared)) | frozenset(declared)
