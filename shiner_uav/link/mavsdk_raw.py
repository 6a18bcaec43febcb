"""MavsdkLink's raw side channel: our own asyncio transport under MAVSDK's ``raw://`` connection.

Used when a tlog is asked for (MAVSDK writes none) and for a serial port (our transport reopens it
after a hang-up or a USB reboot). Both directions pass through pymavlink's parser on the way, so
the link also counts bad packets and other system ids, as the pymavlink backend does.
"""

from __future__ import annotations

from typing import Any, Callable

from shiner_uav.link.base import AUTOPILOT_COMPONENT, LinkResources
from shiner_uav.link.connstr import Endpoint


class RawChannel(LinkResources):
    """_open_raw and the two byte paths. Besides LinkAttributes the link provides: endpoint, _mavsdk
    (the mavsdk.asyncio.Mavsdk) and _threadsafe, and keeps the two parsers set here."""

    endpoint: Endpoint
    _mavsdk: Any
    _rx_parser: Any
    _tx_parser: Any
    _threadsafe: Callable[..., None]

    async def _open_raw(self) -> None:
        """Open the tlog and our transport, then MAVSDK's raw:// connection fed from it."""
        from pymavlink.dialects.v20 import ardupilotmega as mavlink2

        from shiner_uav.link.transport import make_transport

        self._rx_parser = mavlink2.MAVLink(None)
        self._rx_parser.robust_parsing = True
        self._tx_parser = mavlink2.MAVLink(None)
        self._tx_parser.robust_parsing = True
        self._open_tlog()
        self._transport = make_transport(self.endpoint, self._raw_received)
        await self._transport.open()
        raw = self._mavsdk._mavsdk
        await self._mavsdk.add_any_connection("raw://")  # must exist before the subscription
        raw.subscribe_raw_bytes_to_be_sent(lambda data: self._threadsafe(self._raw_send, bytes(data)))

    def _raw_received(self, data: bytes, datagram: bool) -> None:
        """Bytes from the vehicle: count and log what they hold, then hand them all to MAVSDK."""
        parser = self._rx_parser
        if datagram and parser.buf_len() > 0:  # a datagram holds whole packets: the tail left was garbage
            self.counters["bad_packets"] += 1
            parser.buf, parser.buf_index = bytearray(), 0
            parser.expected_length = 8
        from_vehicle = False
        for msg in parser.parse_buffer(data) or []:
            if msg.get_type() == "BAD_DATA":
                self.counters["bad_packets"] += 1
                continue
            self._tlog_write(bytes(msg.get_msgbuf()))
            if msg.get_srcSystem() != self.sysid:
                self.counters["wrong_sysid"] += 1
            elif msg.get_srcComponent() == AUTOPILOT_COMPONENT:
                from_vehicle = True
        if from_vehicle and self._transport is not None:
            self._transport.adopt_peer()
        if self._mavsdk is not None:
            self._mavsdk._mavsdk.pass_received_raw_bytes(data)

    def _raw_send(self, data: bytes) -> None:
        """Bytes MAVSDK sends: out through our transport, each whole packet into the tlog."""
        if self._transport is None or not self._transport.write(data):
            self.counters["send_dropped"] += 1
            return
        self.counters["sent"] += 1
        if self._tlog is not None:
            for msg in self._tx_parser.parse_buffer(data) or []:
                if msg.get_type() != "BAD_DATA":
                    self._tlog_write(bytes(msg.get_msgbuf()))
