"""Neighbour table: acceptance, every rejection changes only a counter, sequence, staleness."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shiner_uav.bus.neighbours import COUNTER_NAMES, NeighbourTable
from shiner_uav.bus.wire import (
    MAX_PAYLOAD_BYTES,
    WIRE_VERSION,
    FlightState,
    StateMessage,
    encode_state,
    state_key,
)

NOW_UNIX = 1_800_000_000.0
SWARM = "test"


def payload(sysid: int = 2, seq: int = 1, **changes) -> bytes:
    fields = dict(
        version=WIRE_VERSION, sysid=sysid, seq=seq, sent_time_s=NOW_UNIX, north_m=float(sysid),
        east_m=-float(sysid), down_m=-20.0, vn_mps=0.0, ve_mps=0.0, vd_mps=0.0, sensor=0.5,
        flight_state=FlightState.SWARMING,
    )
    fields.update(changes)
    return encode_state(StateMessage(**fields))


def key(sysid: int) -> str:
    return state_key(SWARM, sysid)


def snapshot(table: NeighbourTable, now_s: float):
    return [(n.sysid, n.seq, n.north_m) for n in table.fresh(now_s)]


def test_accepts_and_reports_fresh_neighbours_in_sysid_order():
    table = NeighbourTable(own_sysid=1, staleness_s=1.0)
    assert table.offer(key(3), payload(3), now_s=10.0, now_unix_s=NOW_UNIX)
    assert table.offer(key(2), payload(2), now_s=10.2, now_unix_s=NOW_UNIX)
    fresh = table.fresh(10.5)
    assert [n.sysid for n in fresh] == [2, 3]
    assert fresh[0].age_s == pytest.approx(0.3)
    assert fresh[1].received_s == 10.0
    assert fresh[0].flight_state is FlightState.SWARMING
    assert fresh[0].message.sysid == 2
    np.testing.assert_array_equal(table.positions_ne(10.5), [[2.0, -2.0], [3.0, -3.0]])
    assert table.counters["accepted"] == 2
    assert table.count_fresh(10.5, {FlightState.SWARMING}) == 2
    assert table.count_fresh(10.5, {FlightState.READY}) == 0


def test_empty_table_gives_empty_arrays():
    table = NeighbourTable(own_sysid=1, staleness_s=1.0)
    assert table.fresh(0.0) == []
    assert table.positions_ne(0.0).shape == (0, 2)


BAD = {
    "malformed": (key(2), b"\x93garbage"),
    "oversized": (key(2), b"\x00" * (MAX_PAYLOAD_BYTES + 1)),
    "version": (key(2), payload(2, seq=5, version=WIRE_VERSION + 1)),
    "non_finite": (key(2), payload(2, seq=5, north_m=math.nan)),
    "implausible": (key(2), payload(2, seq=5, vn_mps=1e4)),
    "sysid_mismatch": (key(2), payload(4, seq=5)),
    "bad_key": ("shiner/test/state/zero", payload(2, seq=5)),
    "out_of_sequence": (key(2), payload(2, seq=1, north_m=99.0)),
    "own_sysid": (key(1), payload(1, seq=5)),
}


@pytest.mark.parametrize("reason", sorted(BAD))
def test_each_rejection_changes_nothing_but_its_counter(reason):
    table = NeighbourTable(own_sysid=1, staleness_s=1.0)
    assert table.offer(key(2), payload(2, seq=1), now_s=10.0, now_unix_s=NOW_UNIX)
    before_fresh = snapshot(table, 10.1)
    before_counters = dict(table.counters)
    k, p = BAD[reason]
    assert table.offer(k, p, now_s=10.05, now_unix_s=NOW_UNIX) is False
    assert snapshot(table, 10.1) == before_fresh
    assert table.fresh(10.1)[0].received_s == 10.0  # not refreshed by the rejected payload
    expected = dict(before_counters)
    expected[reason] += 1
    assert table.counters == expected
    assert set(table.counters) == set(COUNTER_NAMES)


def test_duplicate_seq_is_out_of_sequence():
    table = NeighbourTable(own_sysid=1, staleness_s=1.0)
    assert table.offer(key(2), payload(2, seq=4), 0.0, NOW_UNIX)
    assert not table.offer(key(2), payload(2, seq=4), 0.1, NOW_UNIX)
    assert table.offer(key(2), payload(2, seq=5), 0.2, NOW_UNIX)
    assert table.counters["out_of_sequence"] == 1


def test_stale_entries_are_dropped():
    table = NeighbourTable(own_sysid=1, staleness_s=0.5)
    table.offer(key(2), payload(2), now_s=0.0, now_unix_s=NOW_UNIX)
    table.offer(key(3), payload(3), now_s=0.4, now_unix_s=NOW_UNIX)
    assert [n.sysid for n in table.fresh(0.5)] == [2, 3]
    assert [n.sysid for n in table.fresh(0.51)] == [3]
    assert table.fresh(1.0) == []
    assert table.positions_ne(1.0).shape == (0, 2)


def test_rebooted_agent_is_heard_again_once_its_entry_went_stale():
    table = NeighbourTable(own_sysid=1, staleness_s=0.5)
    t = NOW_UNIX  # the sender's clock runs with ours (send times are checked per sender)
    assert table.offer(key(2), payload(2, seq=1000, sent_time_s=t), 0.0, t)
    # reboot: seq restarts at 0; refused while the old entry is still fresh ...
    assert not table.offer(key(2), payload(2, seq=0, sent_time_s=t + 0.3), 0.3, t + 0.3)
    # ... accepted once it has gone stale, and sequencing continues from the new seq
    assert table.offer(key(2), payload(2, seq=1, north_m=7.0, sent_time_s=t + 0.6), 0.6, t + 0.6)
    assert snapshot(table, 0.6) == [(2, 1, 7.0)]
    assert not table.offer(key(2), payload(2, seq=1, sent_time_s=t + 0.7), 0.7, t + 0.7)
    assert table.offer(key(2), payload(2, seq=2, sent_time_s=t + 0.8), 0.8, t + 0.8)


def test_staleness_must_be_positive():
    with pytest.raises(ValueError, match="staleness_s"):
        NeighbourTable(own_sysid=1, staleness_s=0.0)


def test_fuzzed_payloads_never_raise_and_only_count():
    import random

    rng = random.Random(1234)
    table = NeighbourTable(own_sysid=1, staleness_s=1.0)
    good = payload(2, seq=10**6)
    assert table.offer(key(2), good, 0.0, NOW_UNIX)
    offered = 1
    for i in range(5000):
        data = bytearray(good)
        for _ in range(rng.randint(1, 6)):
            action = rng.random()
            if action < 0.5 and data:
                data[rng.randrange(len(data))] = rng.randrange(256)
            elif action < 0.75 and data:
                del data[rng.randrange(len(data)):]
            else:
                data[rng.randrange(len(data) + 1):0] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 8)))
        table.offer(key(2), bytes(data), 0.5, NOW_UNIX)
        table.offer(key(3), bytes(rng.randrange(256) for _ in range(rng.randint(0, 300))), 0.5, NOW_UNIX)
        offered += 2
    assert sum(table.counters.values()) == offered
    for n in table.fresh(0.6):
        assert all(math.isfinite(v) for v in (n.north_m, n.east_m, n.down_m, n.vn_mps, n.ve_mps, n.vd_mps))
