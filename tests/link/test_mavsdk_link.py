"""MavsdkLink (the mavsdk 4.x package) against the scripted fake autopilot over UDP loopback."""

from __future__ import annotations

import asyncio
import math
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from shiner_uav.clock import MonotonicClock
from shiner_uav.link import CommandRejected, LinkError, SensorSpec, open_link
from shiner_uav.link.mavsdk_link import MavsdkLink

from .fake_autopilot import FakeAutopilot, FakeConfig



def run(coro, timeout_s: float = 30.0):
    return asyncio.run(asyncio.wait_for(coro, timeout_s))


async def until(predicate, timeout_s: float = 3.0) -> None:
    end = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > end:
            raise AssertionError("condition not met in time")
        await asyncio.sleep(0.01)


async def connected(port: int, cfg: FakeConfig | None = None, **kw):
    cfg = cfg or FakeConfig()
    fake = await FakeAutopilot(port, cfg).start()
    kw.setdefault("stream_timeout_s", 2.0)
    link = MavsdkLink(f"udpout:127.0.0.1:{port}", cfg.sysid, MonotonicClock(), SensorSpec(), **kw)
    await link.open()
    await link.wait_heartbeat(5.0)
    return fake, link


@pytest.mark.parametrize("flavour,raw", [("ardupilot", False), ("px4", True)])
def test_mavsdk_flies_the_lifecycle(udp_port, flavour, raw, tmp_path):
    tlog = tmp_path / "m.tlog" if raw else None

    async def main():
        fake = await FakeAutopilot(udp_port, FakeConfig(flavour=flavour)).start()
        link = MavsdkLink(f"udpout:127.0.0.1:{udp_port}", 1, MonotonicClock(), SensorSpec(), tlog_path=tlog,
                          stream_timeout_s=2.0)
        assert link.raw == raw
        await link.open()
        try:
            await link.wait_heartbeat(5.0)
            hb = next(m for m in fake.received if m.get_type() == "HEARTBEAT")
            assert (hb.get_srcSystem(), hb.get_srcComponent(), hb.type) == (1, 191, mavlink2.MAV_TYPE_ONBOARD_CONTROLLER)
            fake.rel_alt_m = 3.0
            fake.velocity = (0.5, -0.25, 0.0)
            await link.request_streams(10.0)
            assert link.stream_method == "SET_MESSAGE_INTERVAL"
            await until(lambda: link.state().sensor_value is not None and link.state().in_air is not None
                        and link.state().battery_remaining_pct is not None and link.state().vn_mps != 0.0)
            s = link.state()
            assert s.autopilot == flavour and not s.armed
            assert s.mode == ("STABILIZE" if flavour == "ardupilot" else "POSCTL")
            assert s.lat_deg == pytest.approx(47.397742, abs=1e-6) and s.relative_alt_m == pytest.approx(3.0, abs=0.01)
            assert s.alt_amsl_m == pytest.approx(491.0, abs=0.01)
            assert (s.vn_mps, s.ve_mps) == pytest.approx((0.5, -0.25), abs=1e-3)
            assert s.gps_fix_type == 3 and s.in_air is False
            assert s.battery_remaining_pct == pytest.approx(87) and s.sensor_value == pytest.approx(0.25)
            for _ in range(3):
                link.send_velocity_ned(0.0, 0.0, 0.0)
            await link.take_control()
            assert link.state().mode == ("GUIDED" if flavour == "ardupilot" else "OFFBOARD")
            await link.arm()
            assert fake.armed and link.state().armed
            await link.takeoff(10.0)
            takeoff = [c for c in fake.commands if c.command == mavlink2.MAV_CMD_NAV_TAKEOFF][-1]
            if flavour == "ardupilot":
                assert takeoff.param7 == pytest.approx(10.0)
            else:
                assert math.isnan(takeoff.param7) and fake.params["MIS_TAKEOFF_ALT"] == pytest.approx(10.0)
                await link.take_control()  # back from AUTO.TAKEOFF in a real PX4; a no-op here
            link.send_velocity_ned(1.0, 2.0, -0.5)
            await until(lambda: fake.velocity == pytest.approx((1.0, 2.0, -0.5)))
            sp = [m for m in fake.received if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"][-1]
            assert (sp.target_system, sp.target_component, sp.coordinate_frame) == (1, 1, mavlink2.MAV_FRAME_LOCAL_NED)
            assert sp.type_mask == (3527 if flavour == "ardupilot" else 2503)
            assert (sp.get_srcSystem(), sp.get_srcComponent()) == (1, 191)
            await link.set_mode("HOLD")
            assert link.state().mode == ("LOITER" if flavour == "ardupilot" else "HOLD")
            await link.set_mode("BRAKE")
            assert link.state().mode == ("BRAKE" if flavour == "ardupilot" else "HOLD")
            await link.set_mode("RTL")
            assert link.state().mode == "RTL"
            await link.set_mode("LAND")
            assert link.state().mode == "LAND"
            await link.disarm()
            assert not link.state().armed
            assert link.counters["messages"] > 10 and link.counters["setpoints"] == 4
            if flavour == "ardupilot":  # no 20 Hz repeats: GUID_TIMEOUT still brakes a hung agent
                assert sum(m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" for m in fake.received) == 4
        finally:
            await link.close()
            await fake.stop()

    run(main())
    if raw:
        from pymavlink import mavutil

        mlog = mavutil.mavlink_connection(str(tlog))
        seen = set()
        while (m := mlog.recv_match()) is not None:
            seen.add((m.get_type(), m.get_srcComponent()))
        assert {("HEARTBEAT", 1), ("HEARTBEAT", 191), ("COMMAND_LONG", 191), ("COMMAND_ACK", 1)} <= seen


def test_mavsdk_raw_counts_garbage_and_other_systems(udp_port):
    async def main():
        fake, link = await connected(udp_port, raw_transport=True)
        try:
            fake.send(mavlink2.MAVLink_named_value_float_message(0, b"LIGHT", float("nan")))
            await until(lambda: link.counters["bad_values"] >= 1)
            fake.send_raw(b"\x00\x01garbage" * 10)
            fake.send(mavlink2.MAVLink_heartbeat_message(2, 3, 128, 9, 4, 3), sysid=9)
            await until(lambda: link.counters["bad_packets"] >= 1 and link.counters["wrong_sysid"] >= 1)
            await asyncio.sleep(0.2)
            assert link.state().mode == "STABILIZE" and not link.state().armed
            await link.wait_heartbeat(2.0)
        finally:
            await link.close()
            await fake.stop()
    run(main())


def test_mavsdk_rejections_and_fallback(udp_port):
    async def main():
        cfg = FakeConfig(message_interval="unsupported",
                         reject_commands={mavlink2.MAV_CMD_COMPONENT_ARM_DISARM: mavlink2.MAV_RESULT_DENIED})
        fake, link = await connected(udp_port, cfg)
        try:
            await link.request_streams(5.0)
            assert link.stream_method == "REQUEST_DATA_STREAM"
            assert fake.data_streams[mavlink2.MAV_DATA_STREAM_POSITION] == 5
            assert math.isfinite(link.state().lat_deg)
            with pytest.raises(CommandRejected) as err:
                await link.arm()
            assert err.value.command == 400 and err.value.result == mavlink2.MAV_RESULT_DENIED
            with pytest.raises(LinkError, match="unknown ArduPilot Copter mode 'WARP'"):
                await link.set_mode("warp")
        finally:
            await link.close()
            await fake.stop()
    run(main())


def test_mavsdk_picks_the_asked_sysid_and_times_out_otherwise(udp_port):
    async def main():
        fake = await FakeAutopilot(udp_port, FakeConfig(sysid=2)).start()
        link = MavsdkLink(f"udpout:127.0.0.1:{udp_port}", 3, MonotonicClock(), SensorSpec())
        await link.open()
        try:
            with pytest.raises(LinkError, match="no HEARTBEAT from system 3"):
                await link.wait_heartbeat(1.5)
        finally:
            await link.close()
            await fake.stop()
    run(main())


def test_open_link_mavsdk_and_no_signing():
    link = open_link("mavsdk", "/dev/ttyUSB0:57600", 4, MonotonicClock(), SensorSpec(), None)
    from shiner_uav.link import VehicleLink

    # a serial port goes through our own transport (reopened after a hang-up), never MAVSDK's
    assert isinstance(link, MavsdkLink) and link.url == "serial:///dev/ttyUSB0:57600" and link.raw
    assert not open_link("mavsdk", "udpout:127.0.0.1:14550", 4, MonotonicClock(), SensorSpec(), None).raw
    assert isinstance(link, VehicleLink)
    with pytest.raises(LinkError, match="cannot sign"):
        MavsdkLink("udpout:127.0.0.1:16999", 1, MonotonicClock(), SensorSpec(), signing_key=bytes(32))
