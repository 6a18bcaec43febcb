"""The asyncio transport in-process: bad input, signing, TCP, udpout, multiple links, faults."""

from __future__ import annotations

import asyncio
import contextlib
import csv
import json
import time
from pathlib import Path
from typing import Any, Callable

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mock_vehicle.faults import FaultFile, FaultPlan, FaultSpec
from mock_vehicle.server import Endpoint, Server, ServerConfig, parse_endpoint
from mock_vehicle.signing import signing_timestamp_now

KEY = bytes(range(32))
FAST = {"MOCK_BOOT_SCALE": 0.01}


class UdpPeer(asyncio.DatagramProtocol):
    """A GCS on a UDP socket: queue of decoded messages."""

    def __init__(self, key: bytes | None = None, sign: bool = True) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.mav.robust_parsing = True
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = sign
            self.mav.signing.link_id = 1
            self.mav.signing.timestamp = signing_timestamp_now()
        self.queue: asyncio.Queue[Any] = asyncio.Queue()
        self.history: list[Any] = []
        self.transport: Any = None

    def connection_made(self, transport: Any) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr: Any) -> None:
        for m in self.mav.parse_buffer(data) or []:
            self.queue.put_nowait(m)
            self.history.append(m)

    def send(self, msg: Any) -> None:
        self.transport.sendto(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256

    def send_raw(self, data: bytes) -> None:
        self.transport.sendto(data)

    async def expect(self, pred: Callable[[Any], bool], timeout_s: float = 5.0) -> Any:
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            try:
                m = await asyncio.wait_for(self.queue.get(), left)
            except asyncio.TimeoutError:
                return None
            if pred(m):
                return m


def ack_for(command: int) -> Callable[[Any], bool]:
    return lambda m: m.get_type() == "COMMAND_ACK" and m.command == command


def arm_msg() -> Any:
    return mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)


def interval_msg(msg_id: int, hz: float) -> Any:
    return mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 1e6 / hz, 0, 0, 0, 0, 0)


@contextlib.asynccontextmanager
async def running(cfg: ServerConfig):
    """The server running, every vehicle's EKF using its GPS (fast boot)."""
    server = Server(cfg)
    await server.start()
    stop = asyncio.Event()
    task = asyncio.create_task(server.run(stop))
    for _ in range(200):
        if all(h.autopilot.estimator.using_gps for h in server.hosts):
            break
        await asyncio.sleep(0.02)
    try:
        yield server
    finally:
        stop.set()
        await task
        await server.close()


async def peer_to(port: int, **kw: Any) -> UdpPeer:
    loop = asyncio.get_running_loop()
    _, peer = await loop.create_datagram_endpoint(lambda: UdpPeer(**kw), remote_addr=("127.0.0.1", port))
    return peer


def base_cfg(port: int, **kw: Any) -> ServerConfig:
    params = dict(FAST)
    params.update(kw.pop("params", {}))
    return ServerConfig(endpoints=[Endpoint("udpin", "127.0.0.1", port)], params=params, **kw)


def test_parse_endpoint_accepts_pymavlink_strings_and_rejects_bad_ones():
    assert parse_endpoint("udpin:127.0.0.1:14550") == Endpoint("udpin", "127.0.0.1", 14550)
    assert parse_endpoint("udp:0.0.0.0:14550").kind == "udpin"
    assert parse_endpoint("udpout://10.0.0.2:14551") == Endpoint("udpout", "10.0.0.2", 14551)
    assert parse_endpoint("tcpin:127.0.0.1:5760").shifted(2).port == 5762
    for bad in ("serial:/dev/ttyUSB0", "udpin:127.0.0.1", "udpin:host:notaport", "udpin:h:70000"):
        with pytest.raises(ValueError):
            parse_endpoint(bad)


def test_garbage_truncated_and_unknown_frames_are_counted_not_fatal():
    async def main() -> None:
        async with running(base_cfg(15401)) as server:
            peer = await peer_to(15401)
            peer.send_raw(b"\x00\x01garbage\xff" * 10)
            good = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mavlink.MAVLink(None, 255, 190))
            peer.send_raw(good[:7])  # truncated frame
            unknown = bytearray(good)
            unknown[7:10] = (0x39, 0x30, 0x00)  # msgid 12345: not in the dialect
            peer.send_raw(bytes(unknown))
            bad_crc = bytearray(good)
            bad_crc[-1] ^= 0xFF
            peer.send_raw(bytes(bad_crc))
            peer.send_raw(b"")
            await asyncio.sleep(0.2)
            peer.send(arm_msg())
            ack = await peer.expect(ack_for(mavlink.MAV_CMD_COMPONENT_ARM_DISARM))
            assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
            c = server.counters()
            assert c["bad_data"] >= 2 and c["truncated"] >= 1 and c["unknown_msgid"] == 1
    asyncio.run(main())


def test_signing_rejects_unsigned_and_badly_signed_and_signs_replies():
    async def main() -> None:
        async with running(base_cfg(15402, signing_key=KEY)) as server:
            unsigned = await peer_to(15402)
            unsigned.send(arm_msg())
            assert await unsigned.expect(ack_for(mavlink.MAV_CMD_COMPONENT_ARM_DISARM), 0.5) is None
            wrong = await peer_to(15402, key=bytes(32))
            wrong.send(arm_msg())
            assert await wrong.expect(ack_for(mavlink.MAV_CMD_COMPONENT_ARM_DISARM), 0.5) is None
            unsigned.send(mavlink.MAVLink_radio_status_message(200, 180, 80, 90, 85, 0, 0))  # accepted unsigned
            await asyncio.sleep(0.2)
            c = server.counters()
            assert (c["unsigned"], c["bad_signature"]) == (1, 1)
            assert not server.hosts[0].autopilot.armed
            good = await peer_to(15402, key=KEY)
            good.send(arm_msg())
            ack = await good.expect(ack_for(mavlink.MAV_CMD_COMPONENT_ARM_DISARM))
            assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
            assert good.mav.signing.goodsig_count >= 1  # the reply was signed with the key
            assert server.counters()["messages_in"] == 2  # RADIO_STATUS and the signed ARM
    asyncio.run(main())


def test_signed_packets_replayed_or_with_old_timestamps_are_rejected():
    async def main() -> None:
        async with running(base_cfg(15412, signing_key=KEY)) as server:
            good = await peer_to(15412, key=KEY)
            frame = arm_msg().pack(good.mav)
            good.send_raw(frame)
            assert await good.expect(ack_for(mavlink.MAV_CMD_COMPONENT_ARM_DISARM)) is not None
            good.send_raw(frame)  # the same frame again: its timestamp does not move forward
            old = await peer_to(15412, key=KEY)
            old.mav.signing.timestamp = signing_timestamp_now() - 10 * 60 * 100_000  # ten minutes old, a new stream
            old.mav.srcComponent = 191
            old.send(arm_msg())
            await asyncio.sleep(0.3)
            c = server.counters()
            assert (c["replay"], c["old_timestamp"]) == (1, 1)
    asyncio.run(main())


def test_setup_signing_turns_signing_on_for_every_link_and_a_usb_link_accepts_unsigned():
    async def main() -> None:
        cfg = ServerConfig(endpoints=[Endpoint("udpin", "127.0.0.1", 15413), Endpoint("udpin", "127.0.0.1", 15414)],
                           params=dict(FAST), signing_usb_link=1)
        async with running(cfg) as server:
            radio, usb = await peer_to(15413), await peer_to(15414)
            radio.send(mavlink.MAVLink_setup_signing_message(1, 1, list(KEY), signing_timestamp_now()))
            await asyncio.sleep(0.2)
            assert server.hosts[0].signing.enabled and server.hosts[0].autopilot.signing_key == KEY
            radio.send(arm_msg())
            assert await radio.expect(ack_for(mavlink.MAV_CMD_COMPONENT_ARM_DISARM), 0.5) is None
            usb.send(arm_msg())  # ArduPilot's channel 0 (USB) always accepts unsigned packets
            assert await usb.expect(ack_for(mavlink.MAV_CMD_COMPONENT_ARM_DISARM)) is not None
            hb = await radio.expect(lambda m: m.get_type() == "HEARTBEAT")
            assert hb is not None and hb.get_header().incompat_flags & 1  # what it sends is now signed
            assert server.counters()["unsigned"] >= 1
    asyncio.run(main())


def test_tcp_server_link_talks_mavlink():
    async def main() -> None:
        cfg = ServerConfig(endpoints=[Endpoint("tcpin", "127.0.0.1", 15403)], params=dict(FAST))
        async with running(cfg):
            reader, writer = await asyncio.open_connection("127.0.0.1", 15403)
            mav = mavlink.MAVLink(None, 255, 190)
            mav.robust_parsing = True
            writer.write(arm_msg().pack(mav))
            await writer.drain()
            deadline = time.monotonic() + 3
            seen: set[str] = set()
            ack = None
            while time.monotonic() < deadline and (ack is None or "HEARTBEAT" not in seen):
                data = await asyncio.wait_for(reader.read(4096), 3)
                for m in mav.parse_buffer(data) or []:
                    seen.add(m.get_type())
                    if m.get_type() == "COMMAND_ACK":
                        ack = m
            assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
            assert "HEARTBEAT" in seen
            writer.close()
    asyncio.run(main())


def test_udpout_link_sends_to_the_named_address():
    async def main() -> None:
        loop = asyncio.get_running_loop()
        _, listener = await loop.create_datagram_endpoint(UdpPeer, local_addr=("127.0.0.1", 15404))
        cfg = ServerConfig(endpoints=[Endpoint("udpout", "127.0.0.1", 15404)], params=dict(FAST))
        async with running(cfg):
            hb = await listener.expect(lambda m: m.get_type() == "HEARTBEAT")
            assert hb is not None and hb.get_srcSystem() == 1
        listener.transport.close()
    asyncio.run(main())


def test_two_links_both_receive_broadcasts_and_acks_go_to_the_asking_link():
    async def main() -> None:
        cfg = ServerConfig(endpoints=[Endpoint("udpin", "127.0.0.1", 15405), Endpoint("udpin", "127.0.0.1", 15406)],
                           params=dict(FAST))
        async with running(cfg):
            a, b = await peer_to(15405), await peer_to(15406)
            a.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
            b.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
            a.send(arm_msg())
            assert await a.expect(ack_for(mavlink.MAV_CMD_COMPONENT_ARM_DISARM)) is not None
            assert await b.expect(lambda m: m.get_type() == "HEARTBEAT") is not None
            assert await b.expect(ack_for(mavlink.MAV_CMD_COMPONENT_ARM_DISARM), 0.5) is None
    asyncio.run(main())


def test_stream_rates_are_per_link():
    async def main() -> None:
        cfg = ServerConfig(endpoints=[Endpoint("udpin", "127.0.0.1", 15415), Endpoint("udpin", "127.0.0.1", 15416)],
                           params=dict(FAST))
        async with running(cfg):
            agent, gcs = await peer_to(15415), await peer_to(15416)
            agent.send(interval_msg(33, 10.0))
            gcs.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
            await asyncio.sleep(1.0)
            gcs.send(interval_msg(33, 1.0))  # a ground station on another link asks for less
            gcs.send(mavlink.MAVLink_request_data_stream_message(1, 1, mavlink.MAV_DATA_STREAM_ALL, 0, 0))
            await asyncio.sleep(0.3)
            agent.history.clear()
            gcs.history.clear()
            await asyncio.sleep(2.0)
            count = lambda peer: sum(m.get_type() == "GLOBAL_POSITION_INT" for m in peer.history)  # noqa: E731
            assert 17 <= count(agent) <= 23  # still 10 Hz on the agent's link
            assert count(gcs) == 0  # the stop applied to the ground station's own link
    asyncio.run(main())


def test_record_and_events_files(tmp_path: Path):
    async def main() -> None:
        cfg = base_cfg(15407, record_path=tmp_path / "truth.csv", events_path=tmp_path / "events.jsonl", count=2,
                       spawn_ne_m=[(0.0, 0.0), (5.0, 0.0)])
        async with running(cfg):
            peer = await peer_to(15407)
            peer.send(arm_msg())
            assert await peer.expect(ack_for(mavlink.MAV_CMD_COMPONENT_ARM_DISARM)) is not None
            await asyncio.sleep(0.5)
    asyncio.run(main())
    rows = list(csv.DictReader((tmp_path / "truth.csv").open()))
    assert list(rows[0]) == ["time_s", "sysid", "north_m", "east_m", "down_m", "vn_mps", "ve_mps", "vd_mps", "mode", "armed", "brightness"]
    assert {r["sysid"] for r in rows} == {"1", "2"}
    assert float([r for r in rows if r["sysid"] == "2"][0]["north_m"]) == 5.0
    assert 4 <= len(rows) <= 40  # 10 Hz x 2 vehicles for a little more than 0.5 s
    events = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    names = [e["event"] for e in events]
    assert names[:2] == ["ekf_origin_set", "ekf_origin_set"] and "ekf_using_gps" in names  # both vehicles booted
    arm = [e for e in events if e["event"] == "arm"]
    assert len(arm) == 1 and arm[0]["sysid"] == 1 and "time_s" in arm[0]


def test_packet_loss_fault_drops_some_packets_reproducibly():
    def plan(seed: int) -> FaultPlan:
        return FaultPlan(FaultFile(), FaultSpec(loss_rx=0.5), seed)

    fa, fb = plan(3).for_vehicle(1), plan(3).for_vehicle(1)
    assert [fa.drop_rx(1.0) for _ in range(50)] == [fb.drop_rx(1.0) for _ in range(50)]
    fc = plan(4).for_vehicle(2)
    assert 25 < sum(fc.drop_rx(1.0) for _ in range(100)) < 75

    async def main() -> None:
        cfg = base_cfg(15408, faults=FaultPlan(FaultFile(), FaultSpec(loss_tx=1.0), 0))
        async with running(cfg) as server:
            peer = await peer_to(15408)
            peer.send(arm_msg())
            assert await peer.expect(lambda m: True, 0.5) is None
            assert server.counters()["dropped_tx"] > 0
    asyncio.run(main())


def test_outage_and_vehicle_death_silence_the_link():
    async def main() -> None:
        faults = FaultPlan(FaultFile(), FaultSpec(die_at_s=1.5), 0)
        async with running(base_cfg(15409, faults=faults, events_path=None)) as server:
            peer = await peer_to(15409)
            peer.send(interval_msg(33, 5.0))
            assert await peer.expect(lambda m: m.get_type() == "GLOBAL_POSITION_INT") is not None
            for _ in range(100):
                if server.hosts[0].autopilot.dead:
                    break
                await asyncio.sleep(0.05)
            await asyncio.sleep(0.1)
            while not peer.queue.empty():
                peer.queue.get_nowait()
            peer.send(arm_msg())
            assert await peer.expect(lambda m: True, 1.0) is None
            assert server.hosts[0].autopilot.dead
    asyncio.run(main())
