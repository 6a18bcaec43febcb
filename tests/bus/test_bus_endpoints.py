"""Drone and ground-station endpoints on the memory bus, secure: commands, acks, statuses."""

from __future__ import annotations

import asyncio

import pytest

from shiner_uav.bus import open_bus
from shiner_uav.bus.endpoints import DroneEndpoint, GroundStation
from shiner_uav.bus.keyexpr import cmd_key
from shiner_uav.bus.memory import MemoryNetwork
from shiner_uav.bus.messages import encode_message, make_command, make_status
from shiner_uav.bus.wire import FlightState
from shiner_uav.clock import FakeClock
from shiner_uav.keys.roster import OPERATOR

from .secure_helpers import UNIX0, Swarm

SW = "ep"


class World:
    def __init__(self, sysids=(1, 2, 3), offsets=None):
        self.clock = FakeClock(0.0)
        self.swarm = Swarm(SW, list(sysids), self.clock, offsets=offsets)
        self.net = MemoryNetwork()
        self.drones = {}
        self.got: dict[int, list] = {}
        for s in sysids:
            bus = open_bus("memory", SW, s, network=self.net, security=self.swarm.security(s),
                           now_s=self.clock.now, unix_s=self.swarm.unix_s(s))
            ep = DroneEndpoint(bus, SW, s, unix_s=self.swarm.unix_s(s))
            self.got[s] = []
            ep.on_command(lambda cmd, s=s, ep=ep: self._answer(s, ep, cmd))
            self.drones[s] = ep
        gbus = open_bus("memory", SW, None, network=self.net, security=self.swarm.security(OPERATOR),
                        now_s=self.clock.now, unix_s=self.swarm.unix_s(OPERATOR))
        self.ground = GroundStation(gbus, SW, now_s=self.clock.now, unix_s=self.swarm.unix_s(OPERATOR))

    def _answer(self, sysid, ep, cmd):
        self.got[sysid].append(cmd)
        ep.acknowledge(cmd, cmd.kind != "rtl", "ok" if cmd.kind != "rtl" else "no home yet", "hold")

    async def sleep(self, dt):
        self.clock.advance(dt)
        await asyncio.sleep(0)


def test_go_reaches_every_drone_and_every_drone_acknowledges():
    w = World()

    async def main():
        return await w.ground.command("go", [1, 2, 3], reference=(47.0, 8.0, 400.0), sleep=w.sleep)

    result = asyncio.run(main())
    assert result.missing == [] and result.accepted == [1, 2, 3] and result.sends == 1
    assert all(w.got[s][0].reference == (47.0, 8.0, 400.0) for s in (1, 2, 3))
    assert all(w.drones[s].last_cmd_id == result.command.cmd_id for s in (1, 2, 3))


def test_targets_refusals_and_missing_drones():
    w = World()
    w.net.block(3)  # drone 3's acks never arrive

    async def main():
        return await w.ground.command("rtl", [1, 3], targets=[1, 3], timeout_s=2.0, resend_s=0.5, sleep=w.sleep)

    result = asyncio.run(main())
    assert result.refused == [1] and result.acks[1].detail == "no home yet" and result.missing == [3]
    assert w.got[2] == [] and w.drones[2].counters["not_for_us"] >= 1
    assert result.sends >= 4
    # drone 3 got it once, answered every retransmission with the same ack
    assert len(w.got[3]) == 1 and w.drones[3].counters["duplicates"] == result.sends - 1
    assert w.drones[3].counters["acks_published"] == result.sends


def test_a_forged_or_replayed_command_is_never_handed_to_the_agent():
    w = World()
    real = w.ground.send("hold")
    assert [c.cmd_id for c in w.got[1]] == [real.cmd_id]
    forged = make_command(99, "land", UNIX0 + w.clock.now())
    w.net.inject(SW, cmd_key(SW, "land"), encode_message(forged))  # unsigned
    w.net.inject(SW, cmd_key(SW, "land"), w.swarm.signer(2).sign(cmd_key(SW, "land"), encode_message(forged)))
    assert all(len(w.got[s]) == 1 for s in (1, 2, 3))
    c = w.drones[1].bus.counters
    assert c["rejected_unsigned"] == 1 and c["rejected_bad_signature"] == 1


def test_an_older_command_arriving_late_is_superseded():
    w = World()
    t = UNIX0 + w.clock.now()
    land = make_command(11, "land", t)
    go = make_command(12, "go", t + 1.0)
    op = w.swarm.signer(OPERATOR)
    w.clock.advance(0.1)
    w.net.inject(SW, cmd_key(SW, "go"), op.sign(cmd_key(SW, "go"), encode_message(go)))
    w.net.inject(SW, cmd_key(SW, "land"), op.sign(cmd_key(SW, "land"), encode_message(land)))
    assert [c.kind for c in w.got[1]] == ["go"] and w.drones[1].counters["superseded"] == 1


def test_statuses_and_states_reach_the_ground_station_with_offset_clocks():
    w = World(offsets={1: 5.0, 2: -5.0})  # two companions 5 s off, one way and the other
    for k in range(3):
        w.clock.advance(1.0)
        for s in (1, 2, 3):
            st = make_status(s, k, w.swarm.unix_s(s)(), "swarming", FlightState.SWARMING, battery_pct=80 - k,
                             neighbours=2, lat_deg=47.0, lon_deg=8.0)
            w.drones[s].publish_status(st)
    assert sorted(w.ground.statuses) == [1, 2, 3]
    assert w.ground.statuses[2][0].battery_pct == 78
    offsets = w.ground.bus.verifier.clocks.offsets(w.clock.now(), UNIX0 + w.clock.now())
    assert offsets[1] == pytest.approx(5.0, abs=1e-3) and offsets[2] == pytest.approx(-5.0, abs=1e-3)
    from_status = w.ground.clock_offsets()
    assert from_status[1] == pytest.approx(5.0, abs=1e-3) and from_status[3] == pytest.approx(0.0, abs=1e-3)
    assert w.drones[1].authenticated
    with pytest.raises(ValueError, match="sysid"):
        w.drones[1].publish_status(make_status(2, 0, UNIX0, "x", FlightState.GROUND))


def test_bad_commands_from_the_operator_are_counted_not_obeyed():
    w = World()
    op = w.swarm.signer(OPERATOR)
    key = cmd_key(SW, "go")
    w.net.inject(SW, key, op.sign(key, b"\xc1\x00"))
    w.net.inject(SW, key, op.sign(key, encode_message(make_command(5, "land", UNIX0))))
    assert w.got[1] == []
    assert w.drones[1].counters["cmd_malformed"] == 1 and w.drones[1].counters["cmd_kind_mismatch"] == 1
