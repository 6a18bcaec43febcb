"""The AgentRunner on a secure memory bus with a fake clock: the operator's signed go starts the
swarm (its reference point passes the hard limits), signed states flow, the neighbour table sees
only verified ones, a companion 5 s off is still used, a phantom is never used, and a forged go
(unsigned, or signed by a drone's key) is neither obeyed nor answered. (Uses the agent tests'
FakeLink and config helper: integration, not ownership.)"""

from __future__ import annotations

import asyncio

import pytest

from shiner_uav.agent.lifecycle import Phase
from shiner_uav.agent.runner import AgentRunner
from shiner_uav.bus import open_bus
from shiner_uav.bus.endpoints import GroundStation
from shiner_uav.bus.hostile import state_body
from shiner_uav.bus.keyexpr import cmd_key
from shiner_uav.bus.memory import MemoryNetwork
from shiner_uav.bus.messages import encode_message, make_command
from shiner_uav.clock import FakeClock
from tests.agent.conftest import REFERENCE, base_config
from tests.agent.fakes import FakeLink, drive

from .secure_helpers import Swarm

START = {1: (0.0, 0.0, 0.0), 2: (5.0, 2.0, 0.0), 3: (-3.0, 4.0, 0.0)}


def _swarm(clock, net, cfg, swarm, lazy_states=False):
    runners, events = {}, {}
    for s, ned in START.items():
        bus = open_bus("memory", "test", s, network=net, security=swarm.security(s), now_s=clock.now,
                       unix_s=swarm.unix_s(s), lazy_states=lazy_states)
        events[s] = []
        runners[s] = AgentRunner(cfg, s, FakeLink(clock, REFERENCE, start_ned=ned), bus, clock, steps=6,
                                 emit=events[s].append, unix_time=swarm.unix_s(s), require_authenticated=True)
    return runners, events


@pytest.mark.parametrize("lazy_states", [False, True], ids=["verified-at-receipt", "verified-when-used"])
def test_three_agents_take_off_on_the_signed_go_fly_signed_and_ignore_a_phantom_and_forged_gos(lazy_states):
    async def main():
        clock, net = FakeClock(), MemoryNetwork()
        cfg = base_config(reference=None)  # as shipped: the reference point comes with the go
        swarm = Swarm("test", [1, 2, 3], clock, offsets={3: 5.0})
        runners, events = _swarm(clock, net, cfg, swarm, lazy_states)
        ground = GroundStation(open_bus("memory", "test", None, network=net, security=swarm.security("operator"),
                                        now_s=clock.now, unix_s=swarm.unix_s("operator")),
                               "test", now_s=clock.now, unix_s=swarm.unix_s("operator"))
        tasks = {s: asyncio.ensure_future(r.run()) for s, r in runners.items()}
        await drive(clock, 3.0, tick_s=0.05)  # healthy, waiting for the go
        assert all(r.lifecycle.phase is Phase.WAITING_GO for r in runners.values())
        # forged gos: unsigned on the command key, and signed by drone 2's key (not the operator's)
        forged = make_command(77, "go", swarm.unix_s(1)(), None, (REFERENCE.lat_deg, REFERENCE.lon_deg, REFERENCE.alt_m))
        net.inject("test", cmd_key("test", "go"), encode_message(forged))
        net.inject("test", cmd_key("test", "go"), swarm.signer(2).sign(cmd_key("test", "go"), encode_message(forged)))
        await drive(clock, 2.0, tick_s=0.05)
        assert all(r.lifecycle.phase is Phase.WAITING_GO for r in runners.values())
        assert not ground.acks.get(77)
        ref = (REFERENCE.lat_deg, REFERENCE.lon_deg, REFERENCE.alt_m)
        result = await ground.command("go", [1, 2, 3], reference=ref, timeout_s=5.0,
                                      sleep=lambda dt: drive(clock, dt, tick_s=0.05))
        for _ in range(60 * 20):
            if all(t.done() for t in tasks.values()):
                break
            t = swarm.unix_s(1)()
            net.inject("test", "shiner/test/state/9", state_body(9, 1, t, 1.0, 1.0, -10.0))
            await drive(clock, 0.05, tick_s=0.05)
        return runners, tasks, events, result

    runners, tasks, events, result = asyncio.run(main())
    assert result.accepted == [1, 2, 3] and not result.missing, result
    assert all(a.detail == "go: taking off" for a in result.acks.values())
    for s, runner in runners.items():
        assert tasks[s].result() == 0
        assert runner.lifecycle.reference_source == "go"
        steps = [e for e in events[s] if e.get("event") == "step"]
        assert len(steps) == 6 and all(st["neighbours"] == 2 for st in steps), (s, steps)
        assert runner.table.latest(9) is None
        assert runner.table.frame_id != 0 and runner.table.counters["frame_mismatch"] == 0
        assert runner.bus.counters["verified"] >= runner.table.counters["accepted"] > 0
        assert runner.bus.counters["rejected_unsigned"] > 0  # the phantom and the unsigned go
        assert runner.bus.counters["rejected_bad_signature"] + runner.bus.counters["rejected_replayed"] >= 1
        # exactly one go obeyed: the operator's
        ops = [e for e in events[s] if e.get("event") == "operator"]
        assert [(e["kind"], e["accepted"]) for e in ops] == [("go", True)]
        assert runner.operator_bus.counters["acks"] == 1
        if lazy_states:  # swarming, only the states the steps used were verified (dt > publish period)
            assert runner.bus.counters["superseded"] > 0 and runner.bus.pending <= 2


def test_a_go_far_from_the_vehicle_is_refused_by_the_hard_limit_naming_the_distance():
    async def main():
        clock, net = FakeClock(), MemoryNetwork()
        swarm = Swarm("test", [1, 2, 3], clock)
        runners, _ = _swarm(clock, net, base_config(reference=None), swarm)
        ground = GroundStation(open_bus("memory", "test", None, network=net, security=swarm.security("operator"),
                                        now_s=clock.now, unix_s=swarm.unix_s("operator")),
                               "test", now_s=clock.now, unix_s=swarm.unix_s("operator"))
        tasks = [asyncio.ensure_future(r.run()) for r in runners.values()]
        await drive(clock, 3.0, tick_s=0.05)
        far = (REFERENCE.lat_deg + 0.05, REFERENCE.lon_deg, REFERENCE.alt_m)  # ~5.6 km north
        result = await ground.command("go", [1, 2, 3], reference=far, timeout_s=3.0,
                                      sleep=lambda dt: drive(clock, dt, tick_s=0.05))
        await drive(clock, 2.0, tick_s=0.05)
        phases = [r.lifecycle.phase for r in runners.values()]
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        return result, phases

    result, phases = asyncio.run(main())
    assert result.refused == [1, 2, 3] and not result.accepted
    details = [a.detail for a in result.acks.values()]
    assert all(" m from the reference point" in d and "max_distance_m = 1000 m" in d for d in details), details
    assert all(p is Phase.WAITING_GO for p in phases)


def test_lazy_states_keep_the_table_fresh_between_long_steps():
    """Steps of 4 s, longer than the 2 s staleness: the swarming agent still verifies its
    neighbours' newest states every half staleness, so they stay fresh between steps."""
    async def main():
        clock, net = FakeClock(), MemoryNetwork()
        cfg = base_config(rule={"dt_s": 4.0})
        swarm = Swarm("test", [1, 2, 3], clock)
        runners, events = _swarm(clock, net, cfg, swarm, lazy_states=True)
        for r in runners.values():
            r.lifecycle.go_now = True
        tasks = {s: asyncio.ensure_future(r.run()) for s, r in runners.items()}
        fresh_counts = []
        for _ in range(int(60 / 0.05)):
            await drive(clock, 0.05, tick_s=0.05)
            r1 = runners[1]
            if r1.lifecycle.phase is Phase.SWARMING and r1.counters["steps"] >= 1:
                fresh_counts.append(len(r1.table.fresh(clock.now())))
            if all(t.done() for t in tasks.values()):
                break
        return runners, tasks, events, fresh_counts

    runners, tasks, events, fresh_counts = asyncio.run(main())
    assert fresh_counts and min(fresh_counts) == 2, fresh_counts
    steps = [e for e in events[1] if e.get("event") == "step"]
    assert steps and all(st["neighbours"] == 2 for st in steps)
    assert runners[1].bus.counters["superseded"] > 0
