"""Hostile or broken input changes nothing but a counter."""

from __future__ import annotations

import numpy as np

from shiner_uav.bus.wire import WIRE_VERSION, FlightState, StateMessage, encode_state

from .conftest import run_async
from .fakes import UNIX_BASE_S


def _flight(harness, inject: bool):
    async def main():
        h = harness()
        h.add(1, steps=6, start_ned=(0.0, 0.0, 0.0))
        h.add(2, steps=6, start_ned=(5.0, 2.0, 0.0))
        h.start()
        bad_seq = 0

        def hostile():
            nonlocal bad_seq
            bad_seq += 1
            now_unix = UNIX_BASE_S + h.clock.now()
            h.network.inject("test", "shiner/test/state/7", b"\xc1garbage\x00\xff" * 3)  # malformed
            h.network.inject("test", "shiner/test/state/7", b"x" * 4000)  # oversized
            # a well-formed message claiming sysid 9, on sysid 7's key
            liar = StateMessage(WIRE_VERSION, 9, bad_seq, now_unix, 1.0, 1.0, -10.0, 0, 0, 0, 1.0,
                                FlightState.SWARMING)
            h.network.inject("test", "shiner/test/state/7", encode_state(liar))
            nan = StateMessage(WIRE_VERSION, 8, bad_seq, now_unix, float("nan"), 1.0, -10.0, 0, 0, 0, 1.0,
                               FlightState.SWARMING)
            h.network.inject("test", "shiner/test/state/8", encode_state(nan))
            h.network.inject("test", "not/a/state/key", b"\x00")

        for _ in range(60 * 20):
            if all(t.done() for t in h.tasks.values()):
                break
            if inject:
                hostile()
            await h.run(0.05)
        assert all(t.done() for t in h.tasks.values())
        return h

    return run_async(main())


def test_malformed_and_wrong_sysid_payloads_change_only_counters(harness):
    clean = _flight(harness, inject=False)
    dirty = _flight(harness, inject=True)
    for i in (1, 2):
        assert dirty.tasks[i].result() == 0
        a = np.array([[s["north_m"], s["east_m"], s["neighbours"]] for s in clean.of(i, "step")])
        b = np.array([[s["north_m"], s["east_m"], s["neighbours"]] for s in dirty.of(i, "step")])
        np.testing.assert_array_equal(a, b)
        counters = dirty.runners[i].table.counters
        assert counters["malformed"] > 0 and counters["oversized"] > 0
        assert counters["sysid_mismatch"] > 0 and counters["non_finite"] > 0 and counters["bad_key"] > 0
        assert clean.runners[i].table.counters["malformed"] == 0
        assert all(dirty.runners[i].table.latest(bad) is None for bad in (7, 8, 9))
