"""Connection-string parsing (serial forms without a device), MAVSDK URLs, mode tables."""

from __future__ import annotations

import asyncio
import os
import pty

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from shiner_uav.clock import MonotonicClock
from shiner_uav.link import LinkError, SensorSpec
from shiner_uav.link import modes
from shiner_uav.link.connstr import Endpoint, mavsdk_url, parse_connection
from shiner_uav.link.pymavlink_link import PymavlinkLink


@pytest.mark.parametrize("text,endpoint,url", [
    ("udpin:0.0.0.0:14550", Endpoint("udpin", "0.0.0.0", 14550), "udpin://0.0.0.0:14550"),
    ("udp::14550", Endpoint("udpin", "0.0.0.0", 14550), "udpin://0.0.0.0:14550"),
    ("udpout:127.0.0.1:14553", Endpoint("udpout", "127.0.0.1", 14553), "udpout://127.0.0.1:14553"),
    ("udpout://10.0.0.2:14550", Endpoint("udpout", "10.0.0.2", 14550), "udpout://10.0.0.2:14550"),
    ("tcp:localhost:5760", Endpoint("tcp", "localhost", 5760), "tcpout://localhost:5760"),
    ("tcpin:0.0.0.0:5760", Endpoint("tcpin", "0.0.0.0", 5760), "tcpin://0.0.0.0:5760"),
    ("/dev/ttyAMA0,921600", Endpoint("serial", device="/dev/ttyAMA0", baud=921600), "serial:///dev/ttyAMA0:921600"),
    ("/dev/ttyUSB0:57600", Endpoint("serial", device="/dev/ttyUSB0", baud=57600), "serial:///dev/ttyUSB0:57600"),
    ("/dev/ttyUSB0", Endpoint("serial", device="/dev/ttyUSB0", baud=115200), "serial:///dev/ttyUSB0:115200"),
    ("serial:///dev/ttyS1:57600", Endpoint("serial", device="/dev/ttyS1", baud=57600), "serial:///dev/ttyS1:57600"),
    ("/dev/serial/by-id/usb-Hex_ProfiCNC_CubeOrange-if00,115200",
     Endpoint("serial", device="/dev/serial/by-id/usb-Hex_ProfiCNC_CubeOrange-if00", baud=115200),
     "serial:///dev/serial/by-id/usb-Hex_ProfiCNC_CubeOrange-if00:115200"),
    ("COM3,57600", Endpoint("serial", device="COM3", baud=57600), "serial://COM3:57600"),
])
def test_connection_strings_parse(text, endpoint, url):
    assert parse_connection(text) == endpoint
    assert mavsdk_url(parse_connection(text)) == url


@pytest.mark.parametrize("text,message", [
    ("", "empty"), ("udpout:1.2.3.4", "needs HOST:PORT"), ("udpout::14550", "needs a host"),
    ("udpin:0.0.0.0:70000", "bad port '70000'"), ("/dev/ttyUSB0,fast", "bad baud rate 'fast'"),
    ("ttyUSB0", "unknown connection string 'ttyUSB0'"),
])
def test_bad_connection_strings_name_the_problem(text, message):
    with pytest.raises(LinkError, match=message):
        parse_connection(text)


def test_serial_link_over_a_pty():
    """The serial transport reads and writes a tty; a pty stands in for the flight controller."""
    async def main():
        master, slave = pty.openpty()
        os.set_blocking(master, False)
        link = PymavlinkLink(f"{os.ttyname(slave)},57600", 5, MonotonicClock(), SensorSpec())
        await link.open()
        try:
            vehicle = mavlink2.MAVLink(None, 5, 1)
            os.write(master, mavlink2.MAVLink_heartbeat_message(2, 12, 1, 6 << 16, 4, 3).pack(vehicle))
            await link.wait_heartbeat(2.0)
            assert link.state().autopilot == "px4" and link.state().mode == "OFFBOARD"
            parser = mavlink2.MAVLink(None)
            link.send_velocity_ned(1.0, 0.0, 0.0)
            got = []
            for _ in range(50):
                await asyncio.sleep(0.02)
                try:
                    got += parser.parse_buffer(os.read(master, 4096)) or []
                except BlockingIOError:
                    pass
                if any(m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" for m in got):
                    break
            assert any(m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" for m in got)
        finally:
            await link.close()
            os.close(master)
            os.close(slave)
    asyncio.run(asyncio.wait_for(main(), 10))


def test_missing_serial_device_is_a_link_error():
    async def main():
        link = PymavlinkLink("/dev/ttyDOESNOTEXIST,57600", 1, MonotonicClock(), SensorSpec())
        with pytest.raises(LinkError, match="cannot open serial device /dev/ttyDOESNOTEXIST"):
            await link.open()
    asyncio.run(main())


@pytest.mark.parametrize("custom,name", [(0, "STABILIZE"), (4, "GUIDED"), (5, "LOITER"), (6, "RTL"), (9, "LAND"),
                                         (17, "BRAKE"), (16, "POSHOLD"), (21, "SMART_RTL"), (99, "UNKNOWN(99)")])
def test_ardupilot_mode_names(custom, name):
    assert modes.mode_name("ardupilot", custom) == name


@pytest.mark.parametrize("main,sub,name", [(6, 0, "OFFBOARD"), (4, 2, "TAKEOFF"), (4, 3, "HOLD"), (4, 4, "MISSION"),
                                           (4, 5, "RTL"), (4, 6, "LAND"), (3, 0, "POSCTL"), (2, 0, "ALTCTL"),
                                           (1, 0, "MANUAL"), (7, 0, "STABILIZE")])
def test_px4_mode_names_and_numbers(main, sub, name):
    custom = modes.px4_custom_mode(main, sub)
    assert modes.mode_name("px4", custom) == name
    assert modes.do_set_mode_params("px4", name) == (1.0, float(main), float(sub))


def test_px4_offboard_is_393216_and_unknowns_keep_the_number():
    assert modes.px4_custom_mode(6) == 393216
    assert modes.mode_name("px4", 99 << 16) == f"UNKNOWN({99 << 16})"
    assert modes.mode_name(None, 4) == "UNKNOWN(4)"


def test_mode_requests_normalise_across_flavours():
    assert modes.do_set_mode_params("ardupilot", "guided") == (1.0, 4.0, 0.0)
    assert modes.do_set_mode_params("ardupilot", "OFFBOARD") == (1.0, 4.0, 0.0)
    assert modes.do_set_mode_params("ardupilot", "HOLD") == (1.0, 5.0, 0.0)
    assert modes.do_set_mode_params("px4", "GUIDED") == (1.0, 6.0, 0.0)
    assert modes.do_set_mode_params("px4", "LOITER") == (1.0, 4.0, 3.0)
    assert modes.control_mode("px4") == "OFFBOARD" and modes.control_mode("ardupilot") == "GUIDED"
    assert modes.modes_match("ardupilot", "HOLD", "LOITER") and modes.modes_match("px4", "BRAKE", "HOLD")
    assert not modes.modes_match("ardupilot", "BRAKE", "LOITER")
    with pytest.raises(ValueError, match="flavour unknown"):
        modes.do_set_mode_params(None, "LAND")
    with pytest.raises(ValueError, match="unknown ArduPilot Copter mode 'WARP'"):
        modes.do_set_mode_params("ardupilot", "warp")


def test_sensor_spec_validates():
    assert SensorSpec().name == "LIGHT"
    with pytest.raises(ValueError, match="1-10 characters"):
        SensorSpec(name="ELEVENCHARS")
    with pytest.raises(ValueError, match="kind"):
        SensorSpec(kind="gpio")
    with pytest.raises(ValueError, match="message and field"):
        SensorSpec(kind="message", message="SCALED_PRESSURE")


def test_tcp_link_reads_a_stream_split_anywhere():
    """tcp: connects; packets split across reads and garbage between them are handled."""
    async def main():
        got = []
        vehicle = mavlink2.MAVLink(None, 6, 1)
        parser = mavlink2.MAVLink(None)

        async def serve(reader, writer):
            hb = mavlink2.MAVLink_heartbeat_message(2, 3, 128 | 1, 4, 4, 3).pack(vehicle)
            data = b"\x00junk" + hb + hb
            for i in range(0, len(data), 5):  # five bytes at a time
                writer.write(data[i:i + 5])
                await writer.drain()
                await asyncio.sleep(0.001)
            while chunk := await reader.read(1024):
                got.extend(parser.parse_buffer(chunk) or [])

        server = await asyncio.start_server(serve, "127.0.0.1", 0)
        port = server.sockets[0].getsockname()[1]
        link = PymavlinkLink(f"tcp:127.0.0.1:{port}", 6, MonotonicClock(), SensorSpec())
        await link.open()
        try:
            await link.wait_heartbeat(2.0)
            assert link.state().mode == "GUIDED" and link.state().armed
            assert link.counters["bad_packets"] >= 1
            for _ in range(100):
                if any(m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 191 for m in got):
                    break
                await asyncio.sleep(0.01)
            assert any(m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 191 for m in got)
        finally:
            await link.close()
            server.close()
    asyncio.run(asyncio.wait_for(main(), 10))


def test_tcp_connection_refused_is_a_link_error():
    async def main():
        link = PymavlinkLink("tcp:127.0.0.1:1", 1, MonotonicClock(), SensorSpec())
        with pytest.raises(LinkError, match="cannot open tcp:127.0.0.1:1"):
            await link.open()
    asyncio.run(main())


def test_udpin_port_in_use_is_a_link_error():
    import socket

    async def main():
        busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        busy.bind(("127.0.0.1", 0))
        port = busy.getsockname()[1]
        try:
            link = PymavlinkLink(f"udpin:127.0.0.1:{port}", 1, MonotonicClock(), SensorSpec())
            with pytest.raises(LinkError, match=f"cannot open udpin:127.0.0.1:{port}"):
                await link.open()
        finally:
            busy.close()
    asyncio.run(main())
