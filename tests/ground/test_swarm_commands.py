"""Swarm commands from a ground station on the memory bus (real AgentRunners on fake links, a fake
clock): who is expected, resending until answered, accepted / refused / silent and the exit status."""

from __future__ import annotations

import asyncio

from shiner_uav.agent.lifecycle import Phase
from shiner_uav.agent.runner import AgentRunner
from shiner_uav.bus.memory import MemoryBus, MemoryNetwork
from shiner_uav.clock import FakeClock
from shiner_uav.ground.commands import EXIT_NOT_ALL, EXIT_OK, CommandOutcome, expected_sysids, send_command
from shiner_uav.ground.session import open_station
from shiner_uav.keys.roster import Roster
from tests.agent.conftest import REFERENCE, base_config
from tests.agent.fakes import FakeLink, drive, unix_of

REF = (REFERENCE.lat_deg, REFERENCE.lon_deg, REFERENCE.alt_m)


def test_expected_vehicles_come_from_sysids_then_the_roster_then_those_heard():
    roster = Roster("a").with_drone(1, b"\x01" * 32).with_drone(2, b"\x02" * 32).with_drone(5, b"\x05" * 32)
    roster = roster.revoked(5)
    assert expected_sysids([4, 3, 3], roster, [9]) == ([3, 4], "--sysids")
    assert expected_sysids(None, roster, [9]) == ([1, 2], "the roster")
    assert expected_sysids(None, None, {7: 0, 2: 0}) == ([2, 7], "the vehicles heard")
    assert expected_sysids(None, Roster("a"), []) == ([], "the vehicles heard")


def _outcome(acks, expected=(1, 2, 3)):
    out = CommandOutcome("land", 42, list(expected), "--sysids", None, None, 1.8e9, 3)
    for s, (ok, detail) in acks.items():
        out.acks[s] = {"accepted": ok, "detail": detail, "phase": "ending" if ok else "done", "after_s": 0.1 * s}
    return out


def test_the_report_names_each_vehicle_and_fails_unless_every_expected_one_accepted():
    good = _outcome({1: (True, "landing"), 2: (True, "landing"), 3: (True, "already landing")})
    assert good.ok and good.exit_status == EXIT_OK and good.silent == [] and good.refused == []
    assert good.lines()[-1] == "3 expected (--sysids): 3 accepted, 0 refused, 0 silent"
    bad = _outcome({1: (True, "landing"), 2: (False, "a pilot has control (mode LOITER): not overriding"),
                    7: (True, "landing")})
    assert not bad.ok and bad.exit_status == EXIT_NOT_ALL
    assert (bad.accepted, bad.refused, bad.silent, bad.unexpected) == ([1], [2], [3], [7])
    text = "\n".join(bad.lines())
    assert "sysid   2: REFUSED  after 0.20 s, phase done: a pilot has control (mode LOITER): not overriding" in text
    assert "sysid   3: NO ANSWER" in text and "sysid   7: accepted" in text and "(not expected)" in text
    assert text.endswith("3 expected (--sysids): 1 accepted, 1 refused, 1 silent -> NOT every vehicle accepted")
    js = bad.to_json()
    assert js["ok"] is False and js["silent"] == [3] and js["acks"]["2"]["accepted"] is False
    assert _outcome({}, expected=()).exit_status == EXIT_NOT_ALL  # nobody expected is not a success


def _fleet(n=3, running=None):
    clock, net = FakeClock(), MemoryNetwork()
    cfg = base_config(reference=None)
    runners = {}
    for s in running or range(1, n + 1):
        link = FakeLink(clock, REFERENCE, start_ned=(7.0 * s, 0.0, 0.0))
        runners[s] = AgentRunner(cfg, s, link, MemoryBus(net, "t", s), clock, steps=40, unix_time=unix_of(clock),
                                 emit=lambda e: None)
    station = open_station("memory", "t", None, network=net, now_s=clock.now, unix_s=unix_of(clock))
    return clock, runners, station


def test_go_hold_resume_land_from_the_ground_station_every_vehicle_accepts_and_lands():
    async def main():
        clock, runners, station = _fleet()
        tasks = {s: asyncio.ensure_future(r.run()) for s, r in runners.items()}
        sleep = lambda dt: drive(clock, dt, tick_s=0.05)  # noqa: E731
        await drive(clock, 3.0, tick_s=0.05)
        expected, source = expected_sysids(None, None, station.statuses)
        out = {}
        out["go"] = await send_command(station, "go", expected, source, reference=REF, sleep=sleep, now_s=clock.now)
        await drive(clock, 20.0, tick_s=0.05, until=lambda: all(r.lifecycle.phase is Phase.SWARMING
                                                                  for r in runners.values()))
        for kind in ("hold", "resume", "land"):
            out[kind] = await send_command(station, kind, expected, source, sleep=sleep, now_s=clock.now)
            await drive(clock, 2.0, tick_s=0.05)
        await drive(clock, 60.0, tick_s=0.05, until=lambda: all(t.done() for t in tasks.values()))
        return expected, source, out, {s: t.result() for s, t in tasks.items()}

    expected, source, out, codes = asyncio.run(main())
    assert (expected, source) == ([1, 2, 3], "the vehicles heard")
    for kind, o in out.items():
        assert o.ok and o.sends == 1 and o.exit_status == 0, (kind, o.lines())
    assert {a["detail"] for a in out["hold"].acks.values()} == {"holding: stopped where it is"}
    assert {a["detail"] for a in out["land"].acks.values()} == {"landing"}
    assert codes == {1: 0, 2: 0, 3: 0}


def test_a_silent_vehicle_is_named_after_the_timeout_and_the_command_was_resent_meanwhile():
    async def main():
        clock, runners, station = _fleet(running=(1, 2))
        tasks = [asyncio.ensure_future(r.run()) for r in runners.values()]
        await drive(clock, 2.0, tick_s=0.05)
        o = await send_command(station, "go", [1, 2, 3], "--sysids", targets=[1, 2, 3], reference=REF,
                               timeout_s=2.0, resend_s=0.5, sleep=lambda dt: drive(clock, dt, tick_s=0.05),
                               now_s=clock.now)
        refused = await send_command(station, "resume", [1, 2], "--sysids", targets=[1, 2], timeout_s=1.0,
                                     sleep=lambda dt: drive(clock, dt, tick_s=0.05), now_s=clock.now)
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        return o, refused

    o, refused = asyncio.run(main())
    assert o.accepted == [1, 2] and o.silent == [3] and o.exit_status == EXIT_NOT_ALL
    assert 4 <= o.sends <= 5  # resent every 0.5 s for 2 s
    assert "sysid   3: NO ANSWER" in "\n".join(o.lines())
    # resume when nothing holds: both answer, both refuse (taking off, not holding)
    assert refused.refused == [1, 2] and refused.exit_status == EXIT_NOT_ALL
    assert all(a["detail"].startswith("not holding") for a in refused.acks.values())
