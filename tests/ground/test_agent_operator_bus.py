"""The agent's operator bus on a memory bus and a fake clock: 1 Hz status with every field filled,
commands acknowledged (once per cmd_id, again on a retransmission), no answer for another sysid,
the status range-safe, and the publish rate right after a go that brings the reference point."""

from __future__ import annotations

import asyncio
import math

import pytest

from shiner_uav.agent.lifecycle import Phase
from shiner_uav.agent.operator_bus import status_message
from shiner_uav.agent.runner import AgentRunner
from shiner_uav.bus.endpoints import GroundStation
from shiner_uav.bus.memory import MemoryBus, MemoryNetwork
from shiner_uav.bus.wire import frame_id_of
from shiner_uav.clock import FakeClock
from tests.agent.conftest import REFERENCE, base_config
from tests.agent.fakes import FakeLink, drive, unix_of

REF = (REFERENCE.lat_deg, REFERENCE.lon_deg, REFERENCE.alt_m)


def _fleet(sysids=(1, 2), reference=None, **kw):
    clock, net = FakeClock(), MemoryNetwork()
    cfg = base_config(reference=reference)
    runners = {}
    for i, s in enumerate(sysids):
        link = FakeLink(clock, REFERENCE, start_ned=(6.0 * i, 0.0, 0.0))
        runners[s] = AgentRunner(cfg, s, link, MemoryBus(net, "t", s), clock, steps=kw.get("steps", 30),
                                 unix_time=unix_of(clock), emit=lambda e: None)
    ground = GroundStation(MemoryBus(net, "t", None), "t", now_s=clock.now, unix_s=unix_of(clock))
    return clock, net, runners, ground


def _sleep(clock):
    return lambda dt: drive(clock, dt, tick_s=0.05)


def test_status_goes_out_at_1_hz_with_the_phase_position_battery_gps_clock_and_frame():
    async def main():
        clock, _, runners, ground = _fleet()
        tasks = [asyncio.ensure_future(r.run()) for r in runners.values()]
        heard = []
        ground.on_status(lambda st: heard.append((clock.now(), st)))
        await drive(clock, 10.0, tick_s=0.05)
        res = await ground.command("go", [1, 2], reference=REF, timeout_s=3.0, sleep=_sleep(clock))
        await drive(clock, 4.0, tick_s=0.05)
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        return heard, res, runners

    heard, res, runners = asyncio.run(main())
    assert res.accepted == [1, 2]
    of1 = [(t, st) for t, st in heard if st.sysid == 1]
    before = [t for t, _ in of1 if t < 10.0]
    assert 10 <= len(before) <= 11  # 1 Hz, from the start (plus one at once after the go's ack)
    assert [st.seq for _, st in of1] == list(range(len(of1)))
    waiting = [st for t, st in of1 if 3.0 < t < 10.0][-1]
    assert waiting.phase == "waiting_go" and waiting.mode == "STABILIZE" and not waiting.armed
    assert waiting.gps_fix == 3 and waiting.satellites == 12 and waiting.battery_pct == 80
    assert waiting.battery_v == pytest.approx(15.0) and waiting.neighbours == 0  # nobody publishes before the go
    assert waiting.frame_id == 0 and waiting.lat_deg == pytest.approx(REFERENCE.lat_deg, abs=1e-6)
    assert waiting.clock_offset_s == pytest.approx(0.0, abs=1e-6) and waiting.uptime_s > 3.0
    after = [st for t, st in of1 if t > 12.0][-1]
    assert after.phase in ("takeoff", "ready", "swarming") and after.armed
    assert after.frame_id == frame_id_of(*REF) and after.neighbours == 1
    assert after.last_cmd_id == res.command.cmd_id and after.relative_alt_m > 0.5


def test_states_go_out_at_the_publish_rate_as_soon_as_the_go_brings_the_reference():
    # regression: with no reference point an agent publishes nothing; that used to push its publish
    # schedule ahead of the clock on every tick, so after the go it stayed silent for seconds
    async def main():
        clock, net, runners, ground = _fleet(sysids=(1,))
        task = asyncio.ensure_future(runners[1].run())
        await drive(clock, 20.0, tick_s=0.05)
        assert runners[1].counters["published"] == 0
        await ground.command("go", [1], reference=REF, timeout_s=3.0, sleep=_sleep(clock))
        start = runners[1].counters["published"]
        await drive(clock, 2.0, tick_s=0.05)
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        return runners[1].counters["published"] - start

    assert 9 <= asyncio.run(main()) <= 13  # 5 Hz (plus the flight-state changes)


def test_hold_resume_land_are_acknowledged_with_the_phase_and_a_retransmission_gets_the_same_ack():
    async def main():
        clock, net, runners, ground = _fleet()
        tasks = {s: asyncio.ensure_future(r.run()) for s, r in runners.items()}
        await drive(clock, 3.0, tick_s=0.05)
        out = {"go": await ground.command("go", [1, 2], reference=REF, sleep=_sleep(clock))}
        await drive(clock, 12.0, tick_s=0.05, until=lambda: all(r.lifecycle.phase is Phase.SWARMING
                                                                  for r in runners.values()))
        out["hold"] = await ground.command("hold", [1, 2], sleep=_sleep(clock))
        ops_after_hold = [r.operator_bus.counters["acks"] for r in runners.values()]
        ground.resend(out["hold"].command)  # a retransmission: answered again, not obeyed again
        await drive(clock, 0.5, tick_s=0.05)
        ops_after_resend = [r.operator_bus.counters["acks"] for r in runners.values()]
        dup = [r.operator_bus.endpoint.counters["duplicates"] for r in runners.values()]
        out["resume"] = await ground.command("resume", [1, 2], sleep=_sleep(clock))
        out["land2"] = await ground.command("land", [2], targets=[2], sleep=_sleep(clock))
        out["land"] = await ground.command("land", [1, 2], sleep=_sleep(clock))
        codes = {}
        await drive(clock, 60.0, tick_s=0.05, until=lambda: all(t.done() for t in tasks.values()))
        codes = {s: t.result() for s, t in tasks.items()}
        return out, ops_after_hold, ops_after_resend, dup, codes, runners

    out, after_hold, after_resend, dup, codes, runners = asyncio.run(main())
    assert all(not r.missing for r in out.values())
    hold = out["hold"].acks
    assert all(a.accepted and a.detail == "holding: stopped where it is" and a.phase == "hold" for a in hold.values())
    assert after_hold == after_resend and dup == [1, 1]
    assert all(a.accepted and a.detail == "resuming swarming" for a in out["resume"].acks.values())
    # land for sysid 2 only: sysid 1 never answered it (not addressed), sysid 2 lands
    assert set(out["land2"].acks) == {2} and out["land2"].acks[2].phase == "ending"
    land = out["land"].acks
    assert land[1].accepted and land[1].detail == "landing"
    assert land[2].accepted and land[2].detail.startswith("already landing")
    assert codes == {1: 0, 2: 0}
    assert runners[1].operator_bus.endpoint.counters["not_for_us"] == 1


def test_a_runner_that_must_authenticate_refuses_an_unsigned_bus():
    clock, net = FakeClock(), MemoryNetwork()
    cfg = base_config()
    with pytest.raises(ValueError, match="not a signed one"):
        AgentRunner(cfg, 1, FakeLink(clock, REFERENCE), MemoryBus(net, "t", 1), clock, require_authenticated=True)


def test_status_message_turns_every_value_out_of_range_into_unknown():
    snap = {"sysid": 4, "phase": "hold", "flight_state": "HOLD", "mode": "GUIDED\x00\u00e9" + "x" * 40,
            "armed": True, "lat_deg": 0.0, "lon_deg": 0.0, "alt_amsl_m": math.nan, "relative_alt_m": 1e9,
            "battery_pct": 130.0, "battery_v": -3.0, "gps_fix": 12, "satellites": None, "neighbours": 999,
            "failsafe_last": "Position Stale!", "failsafe_age_s": -1.0, "clock_offset_s": 5.0, "uptime_s": math.inf,
            "frame_id": 7}
    msg = status_message(snap, 3, 1.8e9, rejected=-5, last_cmd_id=9)
    assert msg.lat_deg is None and msg.lon_deg is None and msg.alt_amsl_m is None and msg.relative_alt_m is None
    assert msg.battery_pct is None and msg.battery_v is None and msg.gps_fix == 8 and msg.satellites == 0
    assert msg.neighbours == 255 and msg.failsafe == "other" and msg.failsafe_age_s is None
    assert msg.clock_offset_s == -5.0  # the companion's clock minus GPS time: 5 s behind
    assert msg.mode.startswith("GUIDED??") and len(msg.mode) == 24 and msg.uptime_s == 0.0
    assert msg.rejected == 0 and msg.last_cmd_id == 9 and msg.frame_id == 7
    good = status_message({**snap, "lat_deg": 47.1, "lon_deg": 8.5, "battery_pct": 55.4, "failsafe_last": "gps_lost"},
                          0, 1.8e9)
    assert (good.lat_deg, good.lon_deg, good.battery_pct, good.failsafe) == (47.1, 8.5, 55, "gps_lost")
