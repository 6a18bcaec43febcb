"""MAVLink links of a vehicle: connection strings, the per-link parser and encoder, UDP.

Connection strings are pymavlink's: `udpin:HOST:PORT` (bind, reply to whoever sent
last), `udpout:HOST:PORT` (send to that address, take replies from it), `tcpin:HOST:PORT`
(TCP server, every connected client is a peer of the link). `udp:` means udpin as in
pymavlink. Every link has its own pymavlink MAVLink object for sequence numbers and
parser state; the signing key and timestamp are the vehicle's, shared by its links.
Outgoing fields are clamped to their types (wire.py); bad input is counted, never raised.
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mock_vehicle import wire
from mock_vehicle.signing import load_key_bytes

if TYPE_CHECKING:
    from mock_vehicle.server import VehicleHost


@dataclass(frozen=True)
class Endpoint:
    """A parsed connection string."""

    kind: str  # udpin | udpout | tcpin
    host: str
    port: int

    def shifted(self, k: int) -> Endpoint:
        """The same endpoint with the port raised by k (vehicle k of a --count)."""
        return Endpoint(self.kind, self.host, self.port + k)

    def __str__(self) -> str:
        return f"{self.kind}:{self.host}:{self.port}"


def parse_endpoint(text: str) -> Endpoint:
    """Endpoint from "udpin:HOST:PORT" etc.; ValueError naming what is wrong."""
    raw = text.strip()
    kind, sep, rest = raw.partition(":")
    if rest.startswith("//"):
        rest = rest[2:]
    kind = kind.lower()
    if kind == "udp":
        kind = "udpin"
    if not sep or kind not in ("udpin", "udpout", "tcpin"):
        raise ValueError(f"connection string must be udpin:HOST:PORT, udpout:HOST:PORT or tcpin:HOST:PORT, got {text!r}")
    host, sep, port_text = rest.rpartition(":")
    if not sep or not host:
        raise ValueError(f"connection string needs HOST:PORT, got {text!r}")
    try:
        port = int(port_text)
    except ValueError:
        raise ValueError(f"bad port in connection string {text!r}") from None
    if not 1 <= port <= 65535:
        raise ValueError(f"port out of range in connection string {text!r}")
    return Endpoint(kind, host, port)


def load_signing_key(path: str | Path) -> bytes:
    """A 32-byte key: a raw 32-byte file, 64 hex digits, or else SHA-256 of the text (MAVProxy passphrase)."""
    try:
        return load_key_bytes(Path(path).read_bytes())
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


class Link:
    """One endpoint of one vehicle: parser, encoder, transport and counters."""

    def __init__(self, host: VehicleHost, link_id: int, endpoint: Endpoint) -> None:
        self.host = host
        self.link_id = link_id
        self.endpoint = endpoint
        self.tx = mavlink.MAVLink(None, srcSystem=host.autopilot.sysid, srcComponent=1)
        self.tx.signing = host.signing.tx  # one key and one timestamp for every link (GCS_Signing.cpp)
        self.rx = self.new_parser()
        self.transport: Any = None
        self.peer: tuple[str, int] | None = None
        self.tcp_writers: list[asyncio.StreamWriter] = []

    @staticmethod
    def new_parser() -> Any:
        """A pymavlink parser with its own signature check off (signing.py checks)."""
        mav = mavlink.MAVLink(None)
        mav.robust_parsing = True
        return mav

    # -- output --
    def encode(self, msg: Any) -> bytes | None:
        """Pack with this link's sequence number (and signature); fields clamped to their types; None if impossible."""
        counters = self.host.counters
        try:
            buf, clamped = wire.pack(msg, self.tx)
        except wire.EncodeError as exc:
            counters["encode_errors"] += 1
            self.host.server.log_error(f"sysid {self.host.autopilot.sysid}: cannot encode {exc}")
            return None
        if clamped:
            counters["encode_clamped"] += 1
        self.tx.seq = (self.tx.seq + 1) % 256
        return buf

    def write(self, buf: bytes) -> None:
        """Send raw bytes to the peer(s) now."""
        try:
            if self.endpoint.kind == "tcpin":
                for w in list(self.tcp_writers):
                    if w.is_closing():
                        self.tcp_writers.remove(w)
                    else:
                        w.write(buf)
                return
            if self.transport is None or self.transport.is_closing():
                return
            if self.endpoint.kind == "udpout":
                self.transport.sendto(buf)  # connected socket
            elif self.peer is not None:
                self.transport.sendto(buf, self.peer)
        except (OSError, RuntimeError):
            self.host.counters["send_errors"] += 1

    # -- input --
    def feed(self, data: bytes, stream: bool, parser: Any = None, addr: tuple[str, int] | None = None) -> None:
        """Parse received bytes and hand the accepted messages to the autopilot.

        A udpin link replies to the address of the last datagram that held an accepted
        message (garbage, unsigned or rejected packets do not move the reply address).
        """
        host = self.host
        now = time.monotonic()
        mav = parser or self.rx
        counters = host.counters
        try:
            msgs = mav.parse_buffer(data) or []
        except Exception:  # pymavlink raises a few non-MAVError exceptions on odd input
            msgs = []
            counters["bad_data"] += 1
            stream = False
        if not stream and mav.buf_len() > 0:
            counters["truncated"] += 1  # a datagram ends mid-frame: drop the tail
        if not stream:
            mav.buf = bytearray()
            mav.buf_index = 0
            mav.expected_length = mavlink.HEADER_LEN_V1 + 2
        ap = host.autopilot
        signing = host.signing
        good = 0
        for m in msgs:
            mtype = m.get_type()
            if mtype == "BAD_DATA":
                counters["bad_data"] += 1
                continue
            if mtype.startswith("UNKNOWN"):
                counters["unknown_msgid"] += 1
                continue
            if signing.enabled:
                try:
                    rejected = signing.check(bytes(m.get_msgbuf()), m.get_msgId(), self.link_id)
                except Exception:
                    rejected = "bad_signature"
                if rejected is not None:
                    continue
            good += 1
            if addr is not None and good == 1:
                self.peer = addr
            try:
                ap.receive(m, now, self.link_id)
            except Exception as exc:  # a bug must not take down the other vehicles
                counters["handler_errors"] += 1
                host.server.log_error(f"sysid {ap.sysid}: error handling {mtype}: {exc!r}")
        host.flush()


class UdpProtocol(asyncio.DatagramProtocol):
    def __init__(self, link: Link) -> None:
        self.link = link

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        try:
            self._received(data, addr)
        except Exception as exc:  # never let one datagram end the process
            self.link.host.counters["handler_errors"] += 1
            self.link.host.server.log_error(f"datagram from {addr}: {exc!r}")

    def _received(self, data: bytes, addr: tuple[str, int]) -> None:
        link = self.link
        host = link.host
        if host.autopilot.dead:
            return
        if link.endpoint.kind == "udpin" and link.peer is None:
            link.peer = addr
        if link.endpoint.kind != "udpin":
            addr = None
        host.counters["packets_in"] += 1
        faults = host.faults
        if faults is not None and faults.any_link_fault:
            if faults.drop_rx(time.monotonic() - host.server.t0):
                host.counters["dropped_rx"] += 1
                return
            delay = faults.delay_s()
            if delay > 0:
                asyncio.get_running_loop().call_later(delay, link.feed, data, False, None, addr)
                return
        link.feed(data, False, None, addr)

    def error_received(self, exc: Exception) -> None:
        self.link.host.counters["socket_errors"] += 1
