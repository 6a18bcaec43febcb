"""Per-sender clock offsets on a fake clock: offset clocks are heard, held-back messages are late."""

from __future__ import annotations

import pytest

from shiner_uav.bus.clocks import ClockWindow, SenderClocks
from shiner_uav.bus.neighbours import NeighbourTable
from shiner_uav.bus.wire import WIRE_VERSION, FlightState, StateMessage, encode_state

UNIX0 = 1_800_000_000.0


def feed(clocks: SenderClocks, sender, sent_s: float, mono_s: float, unix_s: float) -> str | None:
    verdict = clocks.check(sender, sent_s, mono_s)
    if verdict is None:
        clocks.accept(sender, sent_s, mono_s, unix_s)
    return verdict


def test_a_sender_5_s_off_is_accepted_and_its_offset_reported():
    clocks = SenderClocks()
    for k in range(50):
        mono = 100.0 + 0.2 * k
        latency = 0.01 + 0.02 * (k % 3)
        assert feed(clocks, 2, UNIX0 + mono - latency - 5.0, mono, UNIX0 + mono) is None
        assert feed(clocks, 3, UNIX0 + mono - latency + 5.0, mono, UNIX0 + mono) is None
    offsets = clocks.offsets(110.0, UNIX0 + 110.0)
    assert offsets[2] == pytest.approx(-5.01, abs=0.02) and offsets[3] == pytest.approx(4.99, abs=0.02)
    assert clocks.counters["large_offset"] == 2 and sorted(clocks.large_offsets()) == [2, 3]
    assert clocks.counters["late"] == clocks.counters["early"] == 0


def test_a_message_held_back_longer_than_the_window_is_late():
    clocks = SenderClocks(ClockWindow(late_s=1.0))
    for k in range(10):
        feed(clocks, 2, UNIX0 + k * 0.2, k * 0.2, UNIX0 + k * 0.2)
    # a message sent at t = 1.8 s and delivered at t = 3.5 s (1.7 s late)
    assert clocks.check(2, UNIX0 + 1.8, 3.5) == "late"
    # one delivered 0.8 s late is jitter, not an attack
    assert clocks.check(2, UNIX0 + 1.8, 2.6) is None


def test_a_stamp_far_ahead_is_early_and_a_forward_clock_step_is_followed():
    clocks = SenderClocks(ClockWindow(lead_s=30.0))
    feed(clocks, 2, UNIX0, 0.0, UNIX0)
    assert clocks.check(2, UNIX0 + 1e9, 0.2) == "early"  # a forger's made-up stamp
    assert feed(clocks, 2, UNIX0 + 20.2, 0.2, UNIX0 + 0.2) is None  # NTP stepped its clock +20 s
    assert clocks.counters["clock_step"] == 1
    assert clocks.check(2, UNIX0 + 20.4, 0.4) is None
    assert clocks.check(2, UNIX0 + 0.4, 0.4) == "late"  # the old clock is gone


def test_the_estimate_drifts_down_slowly_only():
    clocks = SenderClocks(ClockWindow(late_s=1.0, drift_sps=1e-3))
    for k in range(5):
        feed(clocks, 2, UNIX0 + k, float(k), UNIX0 + k)
    # a sender clock slewing 0.5 ms/s slower for 1000 s stays within the window
    ok = True
    for k in range(5, 1005):
        ok &= feed(clocks, 2, UNIX0 + k - 0.0005 * (k - 4), float(k), UNIX0 + k) is None
    assert ok


def test_after_silence_the_estimate_starts_afresh():
    clocks = SenderClocks(ClockWindow(reanchor_after_s=10.0))
    feed(clocks, 2, UNIX0, 0.0, UNIX0)
    assert clocks.check(2, UNIX0 - 3600.0, 5.0) == "late"
    assert feed(clocks, 2, UNIX0 - 3600.0, 11.0, UNIX0 + 11.0) is None  # rebooted with a clock an hour back
    assert clocks.counters["clock_step"] == 1


def test_window_must_be_positive():
    with pytest.raises(ValueError, match="late_s"):
        ClockWindow(late_s=0)
    with pytest.raises(ValueError, match="drift_sps"):
        ClockWindow(drift_sps=2.0)


def _state(sysid: int, seq: int, sent_s: float) -> bytes:
    return encode_state(StateMessage(WIRE_VERSION, sysid, seq, sent_s, 1.0, 2.0, -10.0, 0.0, 0.0, 0.0, 0.5,
                                     FlightState.SWARMING))


def test_a_companion_whose_clock_is_5_s_off_still_uses_its_neighbours():
    """Issue 9: the receiver's unix clock is 5 s behind; its neighbours are all heard."""
    table = NeighbourTable(own_sysid=1, staleness_s=2.0)
    for k in range(25):
        mono = 50.0 + 0.2 * k
        for sysid in (2, 3, 4):
            assert table.offer(f"shiner/t/state/{sysid}", _state(sysid, k, UNIX0 + mono - 0.02), mono,
                               UNIX0 + mono - 5.0)
    assert [n.sysid for n in table.fresh(55.0)] == [2, 3, 4]
    assert all(v == pytest.approx(5.0, abs=0.05) for v in table.clock_offsets(55.0, UNIX0 + 55.0 - 5.0).values())
    assert table.clock_counters["large_offset"] == 3


def test_the_table_refuses_a_held_back_state_as_late():
    table = NeighbourTable(own_sysid=1, staleness_s=1.0)
    for k in range(5):
        assert table.offer("shiner/t/state/2", _state(2, k, UNIX0 + 0.2 * k), 0.2 * k, UNIX0 + 0.2 * k)
    assert not table.offer("shiner/t/state/2", _state(2, 10, UNIX0 + 0.9), 2.5, UNIX0 + 2.5)
    assert table.counters["late"] == 1


def test_a_neighbour_whose_clock_steps_back_mid_flight_is_still_heard():
    """Issue 9: a clock step backwards must not stop anything."""
    table = NeighbourTable(own_sysid=1, staleness_s=2.0)
    step = 0.0
    for k in range(30):
        mono = 10.0 + 0.2 * k
        if k == 15:
            step = -60.0  # the sender's NTP steps its clock back a minute
        assert table.offer("shiner/t/state/2", _state(2, k, UNIX0 + mono + step), mono, UNIX0 + mono), k
    assert table.clock_counters["clock_step"] == 1 and table.counters["late"] == 0
    # but a held-back message (not the next seq) is still late
    assert not table.offer("shiner/t/state/2", _state(2, 40, UNIX0 + 15.0 - 60.0 - 5.0), 16.2, UNIX0 + 16.2)
    assert table.counters["late"] == 1
