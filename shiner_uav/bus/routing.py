"""Where states go: `publish`, `subscribe` and `set_position` of every bus, in one place.

A bus (memory, Zenoh, secure) provides `put`, `listen` and `unlisten`; this mixin turns them
into the neighbour exchange of the key scheme (`shiner_uav.bus.keyexpr`):

- all-to-all (no CellGrid, cell_m = 0): publish on ``state/<sysid>``, hear ``state/*``;
- cells (a `shiner_uav.bus.cells.CellGrid`): publish on the cell of the last
  `set_position`, hear the cells near it, moved with hysteresis as the drone moves (new
  cells declared before old ones are undeclared, so nothing is missed at a border);
- a ground station (sysid None) hears every state of both schemes, whatever its grid.

The agent calls ``bus.set_position(north_m, east_m)`` with the position of each state just
before publishing it (a no-op all-to-all), so the same code runs with either scheme.
"""

from __future__ import annotations

from shiner_uav.bus.base import BusError, Callback
from shiner_uav.bus.cells import Cell, CellGrid, CellSubscriptions
from shiner_uav.bus.keyexpr import all_state_wildcards, cell_state_key, cell_wildcard, state_key, state_wildcard

ROUTING_COUNTERS = ("cells_declared", "cells_undeclared", "cell_changes")
"""Counted per endpoint: cell subscriptions declared and undeclared, publication cell changes."""


class StateRouting:
    """Mixin: needs `swarm`, `sysid`, `put`, `listen`, `unlisten` on the class using it."""

    swarm: str
    sysid: int | None

    def _init_routing(self, cells: CellGrid | None, counters: dict[str, int]) -> None:
        self.cells = cells
        self._route_counters = counters
        for name in ROUTING_COUNTERS:
            counters.setdefault(name, 0)
        self._state_callbacks: list[Callback] = []
        self._tracker = CellSubscriptions(cells) if cells is not None and self.sysid is not None else None
        self._pub_cell: Cell | None = None
        self._pub_key: str | None = None
        if self.sysid is not None and cells is None:
            self._pub_key = state_key(self.swarm, self.sysid)

    # -- what the agent uses ------------------------------------------------------------
    @property
    def key(self) -> str | None:
        """The key the next `publish` goes to (None: a ground station, or cells before the
        first `set_position`)."""
        return self._pub_key

    @property
    def subscribed_cells(self) -> frozenset[Cell]:
        """The cells whose states this endpoint listens to (empty all-to-all)."""
        return self._tracker.cells if self._tracker is not None else frozenset()

    def publish(self, payload: bytes) -> None:
        """Send `payload` on this drone's state key (BusError for a ground station, or for a
        cell bus that has no position yet)."""
        if self.sysid is None:
            raise BusError("a ground-station bus (sysid None) has no state key to publish on")
        if self._pub_key is None:
            raise BusError(f"sysid {self.sysid}: the cell scheme needs set_position(north_m, east_m) before publish")
        self.put(self._pub_key, payload)  # type: ignore[attr-defined]

    def subscribe(self, callback: Callback) -> None:
        """`callback(key, payload)` for every state of another drone this endpoint hears."""
        first = not self._state_callbacks
        self._state_callbacks.append(callback)
        if not first:
            return
        if self.sysid is None:
            for expr in all_state_wildcards(self.swarm):
                self.listen(expr, self._on_state)  # type: ignore[attr-defined]
        elif self._tracker is None:
            self.listen(state_wildcard(self.swarm), self._on_state)  # type: ignore[attr-defined]
        else:
            for cell in sorted(self._tracker.cells):
                self.listen(cell_wildcard(self.swarm, *cell), self._on_state)  # type: ignore[attr-defined]

    def set_position(self, north_m: float, east_m: float) -> None:
        """This drone's position in the swarm frame (metres): moves its publication key and
        its cell subscriptions; a no-op all-to-all. BusError for a ground station or for a
        position that is not finite or off the grid (nothing changes then)."""
        if self.sysid is None:
            raise BusError("a ground station has no position: it hears every cell")
        if self._tracker is None or self.cells is None:
            return
        try:
            cell = self.cells.cell_of(north_m, east_m)
            declare, undeclare = self._tracker.plan(north_m, east_m)
        except ValueError as exc:
            raise BusError(f"sysid {self.sysid}: {exc}") from None
        if cell != self._pub_cell:
            if self._pub_cell is not None:
                self._route_counters["cell_changes"] += 1
            self._pub_cell = cell
            self._pub_key = cell_state_key(self.swarm, cell[0], cell[1], self.sysid)
        if not self._state_callbacks:  # nobody listens yet: `subscribe` declares the set
            self._tracker.commit(declare, undeclare)
            return
        declared: list[Cell] = []
        try:
            for c in declare:  # new cells first, then drop the old: no gap
                self.listen(cell_wildcard(self.swarm, *c), self._on_state)  # type: ignore[attr-defined]
                declared.append(c)
        finally:
            self._route_counters["cells_declared"] += len(declared)
            if len(declared) < len(declare):  # a declaration failed: keep the old cells too
                self._tracker.commit(declared, ())
        for c in undeclare:
            self.unlisten(cell_wildcard(self.swarm, *c), self._on_state)  # type: ignore[attr-defined]
        self._route_counters["cells_undeclared"] += len(undeclare)
        self._tracker.commit(declared, undeclare)

    def _on_state(self, key: str, payload: bytes) -> None:
        for callback in list(self._state_callbacks):
            callback(key, payload)
