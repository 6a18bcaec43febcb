"""The cell scheme (issue 12): cell computation, subscription sets, hysteresis, and no gap at a
border on the memory bus (plain and signed)."""

from __future__ import annotations

import math
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shiner_uav.bus import BusError, CellGrid, cell_grid, open_bus
from shiner_uav.bus.cells import CellSubscriptions
from shiner_uav.bus.keyexpr import cell_state_key, cell_wildcard, parse_key
from shiner_uav.bus.memory import MemoryBus, MemoryNetwork
from shiner_uav.bus.neighbours import NeighbourTable
from shiner_uav.bus.wire import WIRE_VERSION, FlightState, StateMessage, decode_state, encode_state
from shiner_uav.clock import FakeClock

from .secure_helpers import UNIX0, Swarm

SW = "cells"


def state(sysid: int, seq: int, north_m: float, east_m: float, t: float = UNIX0) -> bytes:
    return encode_state(StateMessage(WIRE_VERSION, sysid, seq, t, north_m, east_m, -10.0, 0.0, 0.0, 0.0, None,
                                     FlightState.SWARMING))


# -- the grid ------------------------------------------------------------------------------

def test_cell_of_floors_in_both_directions():
    grid = CellGrid(20.0, 20.0)
    assert grid.cell_of(0.0, 0.0) == (0, 0)
    assert grid.cell_of(19.999, 20.0) == (0, 1)
    assert grid.cell_of(-0.001, -20.0) == (-1, -1)
    assert grid.cell_of(-20.001, 45.0) == (-2, 2)


def test_subscription_square_sizes():
    grid = CellGrid(20.0, 20.0)  # cell_m = r, no margin: 3 cells a side from a cell's centre
    assert grid.needed(10.0, 10.0) == {(i, j) for i in (-1, 0, 1) for j in (-1, 0, 1)}
    wide = CellGrid(20.0, 20.0, margin_m=1.0, hysteresis_m=2.0)
    assert len(wide.needed(10.0, 10.0)) == 9
    assert len(wide.needed(0.5, 0.5)) == 16  # near a corner the square spans 4 cells a side
    assert wide.needed(0.5, 0.5) <= wide.kept(0.5, 0.5)
    assert CellGrid(20.0, 20.0).hysteresis_m == 2.0  # default: a tenth of a cell


@pytest.mark.parametrize("kwargs, needle", [
    (dict(cell_m=10.0, radius_m=20.0), "must be >= the neighbour radius"),
    (dict(cell_m=20.0, radius_m=0.0), "radius_m must be > 0"),
    (dict(cell_m=20.0, radius_m=20.0, margin_m=-1.0), "margin_m must be >= 0"),
    (dict(cell_m=20.0, radius_m=20.0, hysteresis_m=-0.5), "hysteresis_m must be >= 0"),
    (dict(cell_m=math.nan, radius_m=20.0), "cell_m must be a finite number"),
    (dict(cell_m="20", radius_m=20.0), "cell_m must be a finite number"),
])
def test_bad_grids_are_refused_naming_the_field(kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        CellGrid(**kwargs)


def test_cell_m_zero_is_all_to_all():
    assert cell_grid(0, 20.0) is None
    assert cell_grid(25.0, 20.0, 2.0) == CellGrid(25.0, 20.0, 2.0)


@pytest.mark.parametrize("north_m", [math.nan, math.inf, 1e12])
def test_positions_off_the_grid_are_refused(north_m):
    with pytest.raises(ValueError, match="north_m"):
        CellGrid(20.0, 20.0).cell_of(north_m, 0.0)


_coord = st.floats(-5000.0, 5000.0, allow_nan=False)


@settings(max_examples=400, deadline=None)
@given(cell_m=st.floats(1.0, 100.0), ratio=st.floats(0.1, 1.0), margin_m=st.floats(0.0, 10.0),
       rx_n=_coord, rx_e=_coord, moved=st.floats(0.0, 1.0), heading=st.floats(0.0, 2 * math.pi),
       dist=st.floats(0.0, 1.0), bearing=st.floats(0.0, 2 * math.pi))
def test_a_neighbour_within_r_is_always_in_a_subscribed_cell(cell_m, ratio, margin_m, rx_n, rx_e, moved,
                                                              heading, dist, bearing):
    """The receiver subscribed at (rx_n, rx_e), then moved up to margin_m: every sender
    within r of where it is now publishes in one of its cells."""
    grid = CellGrid(cell_m, cell_m * ratio, margin_m)
    now_n, now_e = rx_n + moved * margin_m * math.cos(heading), rx_e + moved * margin_m * math.sin(heading)
    r = grid.radius_m * dist
    sender = (now_n + r * math.cos(bearing), now_e + r * math.sin(bearing))
    assert grid.cell_of(*sender) in grid.needed(rx_n, rx_e)


# -- moving subscriptions ------------------------------------------------------------------

def test_subscriptions_move_with_hysteresis_and_never_flap_on_a_border():
    grid = CellGrid(20.0, 20.0, margin_m=1.0, hysteresis_m=3.0)
    subs = CellSubscriptions(grid)
    declare, undeclare = subs.plan(10.0, 10.0)
    assert undeclare == [] and len(declare) == 9
    subs.commit(declare, undeclare)
    changes = 0
    for k in range(200):  # hovering 1 m either side of the border north = 20
        n = 20.0 + (1.0 if k % 2 else -1.0)
        declare, undeclare = subs.plan(n, 10.0)
        subs.commit(declare, undeclare)
        changes += len(declare) + len(undeclare)
        assert grid.needed(n, 10.0) <= subs.cells <= grid.kept(n, 10.0)
    assert changes == 3  # the row north of the border is added once, then kept
    declare, undeclare = subs.plan(200.0, 10.0)  # far away: everything old goes
    assert set(undeclare) == subs.cells and set(declare) == grid.needed(200.0, 10.0)


class RecordingBus(MemoryBus):
    """A memory bus that logs (listen|unlisten, expr) and can fail a declaration."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.log: list[tuple[str, str]] = []
        self.fail_on: str | None = None

    def listen(self, key_expr, callback):
        if key_expr == self.fail_on:
            raise BusError(f"cannot declare {key_expr}")
        self.log.append(("listen", key_expr))
        super().listen(key_expr, callback)

    def unlisten(self, key_expr, callback):
        self.log.append(("unlisten", key_expr))
        super().unlisten(key_expr, callback)


def test_new_cells_are_declared_before_old_ones_go_and_a_failed_declaration_keeps_the_old():
    net = MemoryNetwork()
    grid = CellGrid(10.0, 10.0, margin_m=0.5, hysteresis_m=0.5)
    bus = RecordingBus(net, SW, 1, cells=grid)
    bus.subscribe(lambda k, p: None)
    bus.set_position(5.0, 5.0)
    assert bus.subscribed_cells == grid.needed(5.0, 5.0)
    for east_m in (15.0, 25.0, 35.0):
        bus.log.clear()
        bus.set_position(5.0, east_m)
        kinds = [kind for kind, _ in bus.log]
        assert "unlisten" in kinds and kinds == sorted(kinds)  # every listen before any unlisten
        assert bus.subscribed_cells == grid.needed(5.0, east_m)
    before = bus.subscribed_cells
    bus.fail_on = cell_wildcard(SW, 0, 5)
    with pytest.raises(BusError, match="cannot declare"):
        bus.set_position(5.0, 45.0)
    assert before <= bus.subscribed_cells  # nothing undeclared: still hears the old square
    bus.fail_on = None
    bus.set_position(5.0, 45.0)  # the next update retries the missing cell
    assert bus.subscribed_cells == grid.needed(5.0, 45.0)
    assert bus.counters["cells_undeclared"] > 0 and bus.counters["cell_changes"] == 4


def test_publish_and_position_errors_are_bus_errors():
    net = MemoryNetwork()
    bus = MemoryBus(net, SW, 1, cells=CellGrid(10.0, 10.0))
    with pytest.raises(BusError, match="set_position"):
        bus.publish(b"x")
    with pytest.raises(BusError, match="north_m"):
        bus.set_position(math.nan, 0.0)
    bus.set_position(-1.0, 12.0)
    assert bus.key == cell_state_key(SW, -1, 1, 1)
    with pytest.raises(BusError, match="ground station has no position"):
        MemoryBus(net, SW, None, cells=CellGrid(10.0, 10.0)).set_position(0.0, 0.0)
    flat = MemoryBus(net, SW, 2)
    flat.set_position(500.0, 500.0)  # all-to-all: a no-op
    assert flat.key == "shiner/cells/state/2" and flat.subscribed_cells == frozenset()


# -- no gap at a border (memory bus) -------------------------------------------------------

def fly(buses, paths, steps, radius_m, ground=None):
    """Every step each bus in turn moves to paths[sysid](step), sets its position and
    publishes (so a receiver may still listen from where it was a step ago: the margin);
    then every bus must have heard, this very step, every other within radius_m."""
    heard = {s: {} for s in buses}
    for s, bus in buses.items():
        bus.subscribe(lambda k, p, s=s: heard[s].__setitem__(parse_key(k).sysid, decode_state(p, parse_key(k).sysid)))
        bus.set_position(*paths[s](0))  # where each starts, before anyone publishes
    received_total = 0
    for step in range(steps):
        pos = {s: paths[s](step) for s in buses}
        for s, bus in buses.items():
            bus.set_position(*pos[s])
            bus.publish(state(s, step, *pos[s]))
        for s in buses:
            for other in buses:
                if other != s and math.dist(pos[s], pos[other]) <= radius_m:
                    msg = heard[s].get(other)
                    assert msg is not None and msg.seq == step, (step, s, other, pos[s], pos[other])
        if ground is not None:
            assert all(ground[s].seq == step for s in buses)
    for bus in buses.values():
        received_total += bus.counters["received"]
    return received_total


def test_neighbours_crossing_borders_are_heard_every_step_and_far_ones_are_not_received():
    net = MemoryNetwork()
    grid = CellGrid(10.0, 10.0, margin_m=0.5)
    ids = (1, 2, 3, 4)
    buses = {s: MemoryBus(net, SW, s, cells=grid) for s in ids}
    ground_bus = MemoryBus(net, SW, None, cells=grid)
    ground: dict[int, StateMessage] = {}
    ground_bus.subscribe(lambda k, p: ground.__setitem__(parse_key(k).sysid, decode_state(p, parse_key(k).sysid)))
    paths = {
        1: lambda k: (0.4 * k - 20.0, 0.3 * k - 15.0),  # a diagonal through many cells
        2: lambda k: (0.4 * k - 20.0 + 9.5 * math.cos(k / 7), 0.3 * k - 15.0 + 9.5 * math.sin(k / 7)),  # circles 1
        3: lambda k: (5.0 + 4.0 * math.sin(k / 3), 0.0 + 0.2 * math.cos(k)),  # hovers on the border east = 0
        4: lambda k: (400.0, 400.0 - 0.1 * k),  # far away
    }
    fly(buses, paths, 150, grid.radius_m, ground)
    assert buses[4].counters["received"] == 0  # nobody near: nothing reaches it
    assert ground_bus.counters["received"] == 4 * 150  # the ground hears every cell
    assert buses[1].counters["cell_changes"] >= 8 and buses[2].counters["cells_undeclared"] > 0


def test_a_random_swarm_hears_every_neighbour_and_less_than_all_to_all():
    rng = random.Random(3)
    n, side_m, r = 40, 100.0, 15.0
    start = {s: (rng.uniform(0, side_m), rng.uniform(0, side_m)) for s in range(1, n + 1)}
    vel = {s: (rng.uniform(-1, 1), rng.uniform(-1, 1)) for s in start}
    paths = {s: (lambda k, s=s: (start[s][0] + vel[s][0] * k, start[s][1] + vel[s][1] * k)) for s in start}
    cells_net, flat_net = MemoryNetwork(), MemoryNetwork()
    grid = CellGrid(r, r, margin_m=1.5)
    with_cells = fly({s: MemoryBus(cells_net, SW, s, cells=grid) for s in start}, paths, 40, r)
    all_to_all = fly({s: MemoryBus(flat_net, SW, s) for s in start}, paths, 40, r)
    assert all_to_all == n * (n - 1) * 40
    assert with_cells < 0.6 * all_to_all


# -- signed states in cells ----------------------------------------------------------------

def test_signed_states_cross_cells_and_replays_from_an_old_cell_are_refused():
    clock = FakeClock(0.0)
    swarm = Swarm(SW, [1, 2], clock)
    net = MemoryNetwork()
    grid = CellGrid(10.0, 10.0, margin_m=1.0)
    taps: list[tuple[str, bytes]] = []
    net.taps.append(lambda k, p: taps.append((k, p)))
    a, b = (open_bus("memory", SW, s, network=net, security=swarm.security(s), now_s=clock.now,
                     unix_s=swarm.unix_s(s), cells=grid) for s in (1, 2))
    table = NeighbourTable(1, staleness_s=2.0)
    a.subscribe(lambda k, p: table.offer(k, p, clock.now(), UNIX0 + clock.now()))
    a.set_position(0.0, 0.0)
    for step in range(8):  # b walks east across the border east = 0
        clock.advance(0.2)
        east_m = -4.0 + step
        b.set_position(2.0, east_m)
        b.publish(state(2, step, 2.0, east_m, UNIX0 + clock.now()))
    assert a.counters["verified"] == 8 and table.counters["accepted"] == 8
    keys = [k for k, _ in taps]
    assert f"shiner/{SW}/cell/0/-1/state/2" in keys and f"shiner/{SW}/cell/0/0/state/2" in keys
    attacker = MemoryBus(net, SW, None)  # a host without keys, putting what it recorded
    old_key, old_payload = taps[0]  # recorded in cell (0, -1) before b moved on
    attacker.put(old_key, old_payload)
    assert a.counters["rejected_replayed"] == 1
    net.block(2, 1)  # a fresh state that a has not heard yet...
    clock.advance(0.2)
    b.publish(state(2, 8, 2.0, 4.0, UNIX0 + clock.now()))
    net.unblock(2, 1)
    fresh_key, fresh_payload = taps[-1]
    attacker.put(cell_state_key(SW, 0, -1, 2), fresh_payload)  # ...moved to another cell
    assert a.counters["rejected_bad_signature"] == 1 and table.counters["accepted"] == 8
    attacker.put(fresh_key, fresh_payload)  # on its own cell key it is genuine
    assert table.counters["accepted"] == 9


def test_the_ground_station_hears_states_of_every_cell_and_of_scheme_1():
    from shiner_uav.bus.endpoints import GroundStation

    clock = FakeClock(0.0)
    net = MemoryNetwork()
    ground = GroundStation(MemoryBus(net, SW, None), SW, now_s=clock.now, unix_s=lambda: UNIX0 + clock.now())
    grid = CellGrid(20.0, 20.0)
    for sysid, (n, e) in {1: (0.0, 0.0), 2: (-300.0, 950.0), 3: (5000.0, -5000.0)}.items():
        bus = MemoryBus(net, SW, sysid, cells=grid)
        bus.set_position(n, e)
        bus.publish(state(sysid, 1, n, e))
    MemoryBus(net, SW, 4).publish(state(4, 1, 1.0, 1.0))  # an all-to-all drone
    assert sorted(n.sysid for n in ground.states.fresh(clock.now())) == [1, 2, 3, 4]
