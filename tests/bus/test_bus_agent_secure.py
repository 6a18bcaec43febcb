"""Today's AgentRunner, unchanged, on a secure memory bus with a fake clock: signed states flow,
the neighbour table sees only verified ones, a companion 5 s off is still used, a phantom is
never used. (Uses the agent tests' FakeLink and config helper: integration, not ownership.)"""

from __future__ import annotations

import asyncio

from shiner_uav.agent.runner import AgentRunner
from shiner_uav.bus import open_bus
from shiner_uav.bus.hostile import state_body
from shiner_uav.bus.memory import MemoryNetwork
from shiner_uav.clock import FakeClock
from tests.agent.conftest import base_config
from tests.agent.fakes import FakeLink, drive

from .secure_helpers import Swarm


def test_three_agents_fly_signed_and_ignore_a_phantom_even_with_a_clock_5_s_off():
    async def main():
        clock, net, cfg = FakeClock(), MemoryNetwork(), base_config()
        swarm = Swarm("test", [1, 2, 3], clock, offsets={3: 5.0})
        runners, tasks, events = {}, {}, {}
        for s, ned in ((1, (0.0, 0.0, 0.0)), (2, (5.0, 2.0, 0.0)), (3, (-3.0, 4.0, 0.0))):
            bus = open_bus("memory", "test", s, network=net, security=swarm.security(s), now_s=clock.now,
                           unix_s=swarm.unix_s(s))
            events[s] = []
            runners[s] = AgentRunner(cfg, s, FakeLink(clock, cfg.reference, start_ned=ned), bus, clock, steps=6,
                                     emit=events[s].append, unix_time=swarm.unix_s(s))
        tasks = {s: asyncio.ensure_future(r.run()) for s, r in runners.items()}
        for _ in range(60 * 20):
            if all(t.done() for t in tasks.values()):
                break
            t = swarm.unix_s(1)()
            net.inject("test", "shiner/test/state/9", state_body(9, 1, t, 1.0, 1.0, -10.0))
            await drive(clock, 0.05, tick_s=0.05)
        return runners, tasks, events

    runners, tasks, events = asyncio.run(main())
    for s, runner in runners.items():
        assert tasks[s].result() == 0
        steps = [e for e in events[s] if e.get("event") == "step"]
        assert len(steps) == 6 and all(st["neighbours"] == 2 for st in steps), (s, steps)
        assert runner.table.latest(9) is None
        assert runner.bus.counters["verified"] == runner.table.counters["accepted"] > 0
        assert runner.bus.counters["rejected_unsigned"] > 0
