"""PymavlinkLink against a scripted fake autopilot over real UDP loopback."""

from __future__ import annotations

import asyncio
import math
import struct
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from shiner_uav.clock import FakeClock, MonotonicClock
from shiner_uav.link import CommandRejected, LinkError, SensorSpec, open_link
from shiner_uav.link.pymavlink_link import PymavlinkLink, load_signing_key
from shiner_uav.link.telemetry import streams_for

from .fake_autopilot import FakeAutopilot, FakeConfig


def run(coro, timeout_s: float = 15.0):
    return asyncio.run(asyncio.wait_for(coro, timeout_s))


async def until(predicate, timeout_s: float = 3.0) -> None:
    end = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > end:
            raise AssertionError("condition not met in time")
        await asyncio.sleep(0.01)


def make_link(port: int, sysid: int = 1, **kw) -> PymavlinkLink:
    kw.setdefault("stream_timeout_s", 2.0)
    return PymavlinkLink(f"udpout:127.0.0.1:{port}", sysid, MonotonicClock(), SensorSpec(), **kw)


async def connected(port: int, cfg: FakeConfig | None = None, **kw):
    fake = await FakeAutopilot(port, cfg).start()
    link = make_link(port, sysid=(cfg or FakeConfig()).sysid, **kw)
    await link.open()
    await link.wait_heartbeat(3.0)
    return fake, link


def test_own_heartbeat_identifies_a_companion(udp_port):
    async def main():
        fake, link = await connected(udp_port)
        try:
            await until(lambda: any(m.get_type() == "HEARTBEAT" for m in fake.received))
            hb = next(m for m in fake.received if m.get_type() == "HEARTBEAT")
            assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 191)
            assert hb.type == mavlink2.MAV_TYPE_ONBOARD_CONTROLLER
            assert hb.autopilot == mavlink2.MAV_AUTOPILOT_INVALID
            assert hb.get_msgbuf()[0] == 253  # MAVLink 2 framing
        finally:
            await link.close()
            await fake.stop()
    run(main())


def test_state_decodes_position_velocity_mode_battery_sensor(udp_port):
    async def main():
        fake, link = await connected(udp_port)
        try:
            fake.rel_alt_m = 12.5
            fake.velocity = (1.25, -0.5, -0.75)
            await link.request_streams(10.0)
            await until(lambda: link.state().relative_alt_m == pytest.approx(12.5, abs=1e-3))
            await until(lambda: link.state().sensor_value is not None and link.state().in_air is not None)
            s = link.state()
            assert s.autopilot == "ardupilot" and s.mode == "STABILIZE" and not s.armed
            assert s.lat_deg == pytest.approx(47.397742, abs=1e-7)
            assert s.lon_deg == pytest.approx(8.545594, abs=1e-7)
            assert s.alt_amsl_m == pytest.approx(500.5, abs=1e-3)
            assert (s.vn_mps, s.ve_mps, s.vd_mps) == pytest.approx((1.25, -0.5, -0.75))
            assert s.gps_fix_type == 3
            assert s.battery_remaining_pct == 87 and s.battery_voltage_v == pytest.approx(12.6)
            assert s.sensor_value == pytest.approx(0.25) and s.sensor_time_s is not None
            assert s.in_air is False and s.position_time_s is not None and s.heartbeat_time_s is not None
            assert link.stream_method == "SET_MESSAGE_INTERVAL"
            assert fake.intervals[mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT] == pytest.approx(0.1)
            assert link.missing_streams == []
        finally:
            await link.close()
            await fake.stop()
    run(main())


def test_other_sysids_and_components_are_counted_and_ignored(udp_port):
    async def main():
        fake, link = await connected(udp_port)
        try:
            await link.request_streams(10.0)
            before = link.state()
            hb = mavlink2.MAVLink_heartbeat_message(2, 3, 128 | 1, 9, 4, 3)
            fake.send(hb, sysid=2)  # another vehicle's HEARTBEAT: LAND, armed
            fake.send(mavlink2.MAVLink_global_position_int_message(0, 0, 0, 0, 0, 0, 0, 0, 0), sysid=7)
            fake.send(hb, sysid=1, compid=154)  # a gimbal of our vehicle
            fake.send(mavlink2.MAVLink_named_value_float_message(0, b"LIGHT", 9.0), sysid=3)
            await until(lambda: link.counters["wrong_sysid"] >= 3 and link.counters["other_component"] >= 1)
            await asyncio.sleep(0.1)
            after = link.state()
            assert after.mode == before.mode == "STABILIZE" and not after.armed
            assert after.lat_deg == pytest.approx(before.lat_deg)
            assert after.sensor_value == pytest.approx(0.25)
        finally:
            await link.close()
            await fake.stop()
    run(main())


def test_garbage_bytes_only_count_bad_packets(udp_port):
    async def main():
        fake, link = await connected(udp_port)
        try:
            await link.request_streams(10.0)
            good = fake.global_position().pack(mavlink2.MAVLink(None, 1, 1))
            fake.send_raw(b"\x00\x01garbage\xff" * 20)
            fake.send_raw(b"\xfd\xff\x00\x00\x00\x01\x01")  # a v2 header promising 255 bytes, then nothing
            corrupt = bytearray(good)
            corrupt[-1] ^= 0xFF  # bad CRC
            fake.send_raw(bytes(corrupt))
            fake.send_raw(b"\xfe" + bytes(range(40)))
            await until(lambda: link.counters["bad_packets"] >= 4)
            seen = link.counters["messages"]
            fake.send_raw(good)  # the next good datagram is read whole
            await until(lambda: link.counters["messages"] > seen)
            assert math.isfinite(link.state().lat_deg)
            await link.wait_heartbeat(2.0)
        finally:
            await link.close()
            await fake.stop()
    run(main())


def test_command_ack_addressed_elsewhere_is_ignored(udp_port):
    async def main():
        cfg = FakeConfig(ack_target_system=255)
        fake, link = await connected(udp_port, cfg, command_timeout_s=0.1, command_retries=2)
        try:
            with pytest.raises(CommandRejected) as err:
                await link.arm()
            assert err.value.result == -1 and err.value.command == 400
            assert "COMPONENT_ARM_DISARM" in str(err.value) and "NO_ACK" in str(err.value)
            assert link.counters["ack_not_for_us"] == 3
            assert sum(1 for c in fake.commands if c.command == 400) == 3  # 1 + 2 retries
            assert [c.confirmation for c in fake.commands] == [0, 1, 2]
        finally:
            await link.close()
            await fake.stop()
    run(main())


def test_rejected_command_raises_with_names(udp_port):
    async def main():
        cfg = FakeConfig(reject_commands={mavlink2.MAV_CMD_COMPONENT_ARM_DISARM: mavlink2.MAV_RESULT_DENIED})
        fake, link = await connected(udp_port, cfg)
        try:
            with pytest.raises(CommandRejected) as err:
                await link.arm()
            assert err.value.result == mavlink2.MAV_RESULT_DENIED
            assert "DENIED" in str(err.value) and "COMPONENT_ARM_DISARM" in str(err.value)
            with pytest.raises(CommandRejected) as err:
                await link.takeoff(10.0)  # not armed: the fake answers FAILED
            assert err.value.result == mavlink2.MAV_RESULT_FAILED
        finally:
            await link.close()
            await fake.stop()
    run(main())


def test_no_ack_retries_then_ack_on_a_retry_counts(udp_port):
    async def main():
        fake, link = await connected(udp_port, command_timeout_s=0.3)
        try:
            fake.cfg.ignore_commands.add(400)

            async def answer_later():
                await until(lambda: len(fake.commands) >= 2)
                fake.cfg.ignore_commands.clear()

            helper = asyncio.ensure_future(answer_later())
            await link.arm()
            await helper
            assert link.state().armed
            assert len(fake.commands) >= 3
        finally:
            await link.close()
            await fake.stop()
    run(main())


@pytest.mark.parametrize("flavour,control,custom", [("ardupilot", "GUIDED", 4), ("px4", "OFFBOARD", 6 << 16)])
def test_take_control_and_modes_per_flavour(udp_port, flavour, control, custom):
    async def main():
        fake, link = await connected(udp_port, FakeConfig(flavour=flavour))
        try:
            assert link.state().autopilot == flavour
            assert link.state().mode == ("STABILIZE" if flavour == "ardupilot" else "POSCTL")
            await link.request_streams(10.0)
            await link.take_control()
            assert fake.custom_mode == custom and link.state().mode == control
            cmd = [c for c in fake.commands if c.command == mavlink2.MAV_CMD_DO_SET_MODE][-1]
            assert (cmd.param1, cmd.param2, cmd.param3) == ((1, 4, 0) if flavour == "ardupilot" else (1, 6, 0))
            await link.arm()
            assert link.state().armed
            await link.takeoff(10.0)
            takeoff = [c for c in fake.commands if c.command == mavlink2.MAV_CMD_NAV_TAKEOFF][-1]
            assert takeoff.param7 == pytest.approx(10.0 if flavour == "ardupilot" else 498.0, abs=1e-3)
            await link.set_mode("HOLD")
            assert link.state().mode == ("LOITER" if flavour == "ardupilot" else "HOLD")
            await link.set_mode("LAND")
            assert link.state().mode == "LAND"
            await link.set_mode("RTL")
            assert link.state().mode == "RTL"
            await link.set_mode("BRAKE")
            assert link.state().mode == ("BRAKE" if flavour == "ardupilot" else "HOLD")
            await link.disarm()
            assert not link.state().armed
            with pytest.raises(LinkError, match="unknown"):
                await link.set_mode("WARP")
        finally:
            await link.close()
            await fake.stop()
    run(main())


def test_mode_not_shown_in_heartbeat_raises(udp_port):
    async def main():
        fake, link = await connected(udp_port, FakeConfig(apply_mode=False), mode_confirm_timeout_s=0.5)
        try:
            with pytest.raises(LinkError, match="HEARTBEAT still shows STABILIZE"):
                await link.take_control()
        finally:
            await link.close()
            await fake.stop()
    run(main())


@pytest.mark.parametrize("behaviour", ["unsupported", "ignore"])
def test_message_interval_falls_back_to_request_data_stream(udp_port, behaviour):
    async def main():
        fake, link = await connected(udp_port, FakeConfig(message_interval=behaviour), command_timeout_s=0.1)
        try:
            await link.request_streams(5.0)
            assert link.stream_method == "REQUEST_DATA_STREAM"
            assert fake.intervals == {}
            assert fake.data_streams[mavlink2.MAV_DATA_STREAM_POSITION] == 5
            assert fake.data_streams[mavlink2.MAV_DATA_STREAM_EXTENDED_STATUS] == 5
            assert math.isfinite(link.state().lat_deg)
            tried = [c for c in fake.commands if c.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL]
            # unanswered: gave up after the first message (4 attempts), not all of them
            assert len(tried) == (len(streams_for("ardupilot")) if behaviour == "unsupported" else 4)
            # the fallback asks for the groups that carry what is needed, never for MAV_DATA_STREAM_ALL
            assert set(fake.data_streams) == {mavlink2.MAV_DATA_STREAM_POSITION,
                                              mavlink2.MAV_DATA_STREAM_EXTENDED_STATUS, mavlink2.MAV_DATA_STREAM_EXTRA3}
        finally:
            await link.close()
            await fake.stop()
    run(main())


def test_missing_position_stream_raises_naming_it(udp_port):
    async def main():
        fake, link = await connected(udp_port, FakeConfig(message_interval="unsupported"), stream_timeout_s=0.5)
        fake.telemetry = lambda msg_id: None  # a vehicle that sends nothing but HEARTBEAT
        try:
            with pytest.raises(LinkError, match="no GLOBAL_POSITION_INT.*REQUEST_DATA_STREAM"):
                await link.request_streams(5.0)
        finally:
            await link.close()
            await fake.stop()
    run(main())


def test_wait_heartbeat_times_out_naming_the_system(udp_port):
    async def main():
        link = make_link(udp_port, sysid=4)
        await link.open()
        try:
            with pytest.raises(LinkError, match="no HEARTBEAT from system 4"):
                await link.wait_heartbeat(0.3)
        finally:
            await link.close()
    run(main())


def test_velocity_setpoint_fields(udp_port):
    async def main():
        fake, link = await connected(udp_port, FakeConfig(sysid=3))
        try:
            link.send_velocity_ned(1.5, -2.0, 0.25)
            await until(lambda: any(m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" for m in fake.received))
            sp = next(m for m in fake.received if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED")
            assert (sp.target_system, sp.target_component) == (3, 1)
            assert sp.coordinate_frame == mavlink2.MAV_FRAME_LOCAL_NED and sp.type_mask == 3527
            assert (sp.vx, sp.vy, sp.vz) == pytest.approx((1.5, -2.0, 0.25))
            assert (sp.get_srcSystem(), sp.get_srcComponent()) == (3, 191)
            assert 0 <= sp.time_boot_ms < 60_000
            with pytest.raises(ValueError, match="vn_mps"):
                link.send_velocity_ned(float("nan"), 0.0, 0.0)
        finally:
            await link.close()
            await fake.stop()
    run(main())


def test_tlog_holds_sent_and_received_packets(udp_port, tmp_path):
    async def main():
        path = tmp_path / "flight.tlog"
        fake = await FakeAutopilot(udp_port).start()
        link = make_link(udp_port, tlog_path=path)
        await link.open()
        try:
            await link.wait_heartbeat(3.0)
            link.send_velocity_ned(0.0, 0.0, 0.0)
            await asyncio.sleep(0.3)
        finally:
            await link.close()
            await fake.stop()
        return path

    path = run(main())
    from pymavlink import mavutil

    mlog = mavutil.mavlink_connection(str(path))
    types: set[tuple[str, int]] = set()
    stamps = []
    while (m := mlog.recv_match()) is not None:
        types.add((m.get_type(), m.get_srcComponent()))
        stamps.append(m._timestamp)
    assert ("HEARTBEAT", 1) in types and ("HEARTBEAT", 191) in types
    assert ("SET_POSITION_TARGET_LOCAL_NED", 191) in types
    assert all(abs(t - time.time()) < 60 for t in stamps)
    raw = path.read_bytes()
    assert abs(struct.unpack(">Q", raw[:8])[0] / 1e6 - time.time()) < 60 and raw[8] == 253


def test_signed_link_talks_to_a_signed_vehicle_and_drops_unsigned(udp_port):
    key = bytes(range(32))

    async def main():
        fake = FakeAutopilot(udp_port)
        for mav in (fake.mav, fake.parser):
            mav.signing.secret_key = key
            mav.signing.sign_outgoing = True
            mav.signing.timestamp = int((time.time() - 1420070400) * 100_000)
        await fake.start()
        link = make_link(udp_port, signing_key=key)
        await link.open()
        try:
            await link.wait_heartbeat(3.0)
            await link.arm()
            assert fake.armed and link.state().armed
            unsigned = mavlink2.MAVLink(None, 1, 1)
            bad = mavlink2.MAVLink_heartbeat_message(2, 3, 0, 9, 4, 3).pack(unsigned)
            before = link.counters["bad_packets"]
            fake.send_raw(bad)
            await until(lambda: link.counters["bad_packets"] > before)
            assert link.state().mode != "LAND"
        finally:
            await link.close()
            await fake.stop()
    run(main())


def test_signing_key_file_forms(tmp_path):
    hexfile = tmp_path / "k.hex"
    hexfile.write_text(bytes(range(32)).hex() + "\n")
    assert load_signing_key(hexfile) == bytes(range(32))
    raw = tmp_path / "k.bin"
    raw.write_bytes(bytes(range(1, 33)))
    assert load_signing_key(raw) == bytes(range(1, 33))
    phrase = tmp_path / "k.txt"
    phrase.write_text("secret swarm\n")
    assert len(load_signing_key(phrase)) == 32


def test_heartbeat_period_and_timeouts_follow_the_injected_clock(udp_port):
    async def main():
        clock = FakeClock()
        fake = await FakeAutopilot(udp_port).start()
        fake.send_heartbeats = False
        link = PymavlinkLink(f"udpout:127.0.0.1:{udp_port}", 1, clock, SensorSpec())
        await link.open()
        try:
            count = lambda: sum(1 for m in fake.received if m.get_type() == "HEARTBEAT")  # noqa: E731
            await until(lambda: count() == 1)
            await asyncio.sleep(0.2)
            assert count() == 1  # the fake clock has not moved
            await clock.run_for(3.0, tick_s=0.5)
            await until(lambda: count() == 4)
            waiting = asyncio.ensure_future(link.wait_heartbeat(5.0))
            await clock.run_for(4.9, tick_s=0.7)
            assert not waiting.done()
            await clock.run_for(0.2, tick_s=0.1)
            with pytest.raises(LinkError, match="within 5 s"):
                await waiting
        finally:
            await link.close()
            await fake.stop()
    run(main())


def test_open_link_builds_backends_and_rejects_bad_input():
    from shiner_uav.link import VehicleLink

    link = open_link("pymavlink", "udpout:127.0.0.1:16999", 2, MonotonicClock(), SensorSpec(), None)
    assert isinstance(link, PymavlinkLink) and link.sysid == 2 and isinstance(link, VehicleLink)
    with pytest.raises(LinkError, match="unknown link backend 'ros'"):
        open_link("ros", "udpout:127.0.0.1:16999", 2, MonotonicClock(), SensorSpec(), None)
    with pytest.raises(LinkError, match="sysid"):
        open_link("pymavlink", "udpout:127.0.0.1:16999", 0, MonotonicClock(), SensorSpec(), None)
    with pytest.raises(LinkError, match="bad port"):
        open_link("pymavlink", "udpout:127.0.0.1:0", 2, MonotonicClock(), SensorSpec(), None)
    with pytest.raises(LinkError, match="unknown MAVLink message 'NOPE'"):
        PymavlinkLink("udpin:0.0.0.0:16999", 1, MonotonicClock(), SensorSpec(kind="message", message="NOPE", field="x"))


def test_udpin_answers_the_vehicle_not_a_stray_sender(udp_port):
    """A listening link answers the sender of valid vehicle packets; garbage or another system from a
    different address must not divert its setpoints."""
    import socket

    async def main():
        link = PymavlinkLink(f"udpin:127.0.0.1:{udp_port}", 1, MonotonicClock(), SensorSpec())
        await link.open()
        vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        stray = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for s in (vehicle, stray):
            s.bind(("127.0.0.1", 0))
            s.setblocking(False)
        try:
            mav = mavlink2.MAVLink(None, 1, 1)
            link.send_velocity_ned(0.0, 0.0, 0.0)
            assert link.counters["send_dropped"] >= 1  # nobody to talk to yet
            stray.sendto(b"\xfd\x09garbage-not-mavlink\xfe\x00", ("127.0.0.1", udp_port))
            other = mavlink2.MAVLink(None, 9, 1)
            stray.sendto(mavlink2.MAVLink_heartbeat_message(2, 3, 0, 4, 4, 3).pack(other), ("127.0.0.1", udp_port))
            await until(lambda: link.counters["bad_packets"] >= 1 and link.counters["wrong_sysid"] >= 1)
            assert link._transport.peer is None
            vehicle.sendto(mavlink2.MAVLink_heartbeat_message(2, 3, 0, 4, 4, 3).pack(mav), ("127.0.0.1", udp_port))
            await link.wait_heartbeat(2.0)
            assert link._transport.peer == vehicle.getsockname()
            stray.sendto(b"\x00garbage", ("127.0.0.1", udp_port))
            await until(lambda: link.counters["bad_packets"] >= 2)
            assert link._transport.peer == vehicle.getsockname()
            link.send_velocity_ned(1.0, 0.0, 0.0)
            await asyncio.sleep(0.05)
            parser = mavlink2.MAVLink(None)
            got = []
            while True:
                try:
                    got += parser.parse_buffer(vehicle.recv(2048)) or []
                except BlockingIOError:
                    break
            assert any(m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" for m in got)
            with pytest.raises(BlockingIOError):
                stray.recv(2048)
        finally:
            vehicle.close()
            stray.close()
            await link.close()
    run(main())


def test_non_finite_sensor_value_is_not_a_reading(udp_port):
    async def main():
        fake, link = await connected(udp_port)
        try:
            await until(lambda: link.state().sensor_value is not None)
            fake.send(mavlink2.MAVLink_named_value_float_message(0, b"LIGHT", float("nan")))
            fake.send(mavlink2.MAVLink_named_value_float_message(0, b"LIGHT", float("inf")))
            await until(lambda: link.counters["bad_values"] >= 2)
            assert link.state().sensor_value == pytest.approx(0.25)
        finally:
            await link.close()
            await fake.stop()
    run(main())


def test_sensor_from_another_message_field(udp_port):
    async def main():
        fake = await FakeAutopilot(udp_port).start()
        sensor = SensorSpec(kind="message", message="SCALED_PRESSURE", field="temperature")
        link = PymavlinkLink(f"udpout:127.0.0.1:{udp_port}", 1, MonotonicClock(), sensor)
        await link.open()
        try:
            await link.wait_heartbeat(3.0)
            fake.send(mavlink2.MAVLink_scaled_pressure_message(0, 1013.0, 0.0, 2150))
            await until(lambda: link.state().sensor_value == 2150.0)
        finally:
            await link.close()
            await fake.stop()
    run(main())
