"""Byte transports on the asyncio loop: UDP (in/out), TCP (client/server); serial in serial_transport.

Each calls ``on_data(data: bytes, datagram: bool)`` on the event loop thread as bytes
arrive (``datagram`` True for UDP, where one datagram holds whole packets) and offers a
synchronous, non-blocking ``write(data) -> bool`` (False when the bytes were dropped).
"""

from __future__ import annotations

import asyncio
import socket
from typing import Callable

from shiner_uav.link.base import LinkError
from shiner_uav.link.connstr import Endpoint

OnData = Callable[[bytes, bool], None]


class Transport:
    """Common shape of the transports."""

    endpoint: Endpoint
    dropped_writes: int = 0

    async def open(self) -> None: ...

    def write(self, data: bytes) -> bool: ...

    def adopt_peer(self) -> None:
        """The bytes just handed to on_data held a valid packet from the vehicle: answer that sender."""

    async def close(self) -> None: ...


class _UdpProtocol(asyncio.DatagramProtocol):
    def __init__(self, owner: "UdpTransport") -> None:
        self.owner = owner

    def datagram_received(self, data: bytes, addr: tuple) -> None:
        self.owner._received(data, addr)

    def error_received(self, exc: Exception) -> None:  # ICMP port unreachable before the peer is up
        self.owner.socket_errors += 1


class UdpTransport(Transport):
    """udpin: bind and answer the vehicle; udpout: send to the endpoint, hear its replies.

    udpin answers the last sender whose datagram held a valid packet from the vehicle (the link
    calls adopt_peer()), not merely the last sender: a stray datagram (garbage, another system)
    must not divert the setpoints.
    """

    def __init__(self, endpoint: Endpoint, on_data: OnData) -> None:
        self.endpoint = endpoint
        self._on_data = on_data
        self._transport: asyncio.DatagramTransport | None = None
        self._peer: tuple | None = None if endpoint.kind == "udpin" else (endpoint.host, endpoint.port)
        self._sender: tuple | None = None
        self.socket_errors = 0
        self.dropped_writes = 0

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        ep = self.endpoint
        try:
            if ep.kind == "udpin":
                # no SO_REUSEADDR: a second process on the same port must fail loudly, not share it
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                sock.bind((ep.host, ep.port))
            else:
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                sock.bind(("0.0.0.0", 0))
                self._peer = (socket.gethostbyname(ep.host), ep.port)
            sock.setblocking(False)
            self._transport, _ = await loop.create_datagram_endpoint(lambda: _UdpProtocol(self), sock=sock)
        except OSError as exc:
            raise LinkError(f"cannot open {ep}: {exc}") from exc

    def _received(self, data: bytes, addr: tuple) -> None:
        if self.endpoint.kind != "udpin" and addr != self._peer:  # udpout hears only its vehicle
            self.socket_errors += 1
            return
        self._sender = addr
        self._on_data(data, True)

    def adopt_peer(self) -> None:
        if self.endpoint.kind == "udpin" and self._sender is not None:
            self._peer = self._sender

    @property
    def peer(self) -> tuple | None:
        """Where writes go (None for udpin until the vehicle has spoken)."""
        return self._peer

    def write(self, data: bytes) -> bool:
        if self._transport is None or self._peer is None:
            self.dropped_writes += 1
            return False
        self._transport.sendto(data, self._peer)
        return True

    async def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None


class TcpTransport(Transport):
    """tcp: connect to HOST:PORT; tcpin: listen and talk to the latest client."""

    def __init__(self, endpoint: Endpoint, on_data: OnData) -> None:
        self.endpoint = endpoint
        self._on_data = on_data
        self._writer: asyncio.StreamWriter | None = None
        self._server: asyncio.base_events.Server | None = None
        self._tasks: set[asyncio.Task] = set()
        self.dropped_writes = 0

    async def open(self) -> None:
        ep = self.endpoint
        try:
            if ep.kind == "tcp":
                reader, writer = await asyncio.open_connection(ep.host, ep.port)
                self._attach(reader, writer)
            else:
                self._server = await asyncio.start_server(self._attach, ep.host, ep.port, reuse_address=True)
        except OSError as exc:
            raise LinkError(f"cannot open {ep}: {exc}") from exc

    def _attach(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        if self._writer is not None:
            self._writer.close()
        self._writer = writer
        task = asyncio.ensure_future(self._pump(reader, writer))
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _pump(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            while data := await reader.read(4096):
                self._on_data(data, False)
        except (ConnectionError, OSError):
            pass
        finally:
            if self._writer is writer:
                self._writer = None

    def write(self, data: bytes) -> bool:
        if self._writer is None or self._writer.is_closing():
            self.dropped_writes += 1
            return False
        self._writer.write(data)
        return True

    async def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        if self._server is not None:
            self._server.close()
            self._server = None
        for task in list(self._tasks):
            task.cancel()


def make_transport(endpoint: Endpoint, on_data: OnData) -> Transport:
    """The transport for an endpoint kind."""
    if endpoint.kind in ("udpin", "udpout"):
        return UdpTransport(endpoint, on_data)
    if endpoint.kind in ("tcp", "tcpin"):
        return TcpTransport(endpoint, on_data)
    from shiner_uav.link.serial_transport import SerialTransport

    return SerialTransport(endpoint, on_data)
