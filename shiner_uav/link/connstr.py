"""Connection strings: pymavlink forms parsed into an Endpoint, and MAVSDK URLs from it.

Accepted (pymavlink style, plus the MAVSDK ``scheme://`` spelling of the same):
  udpin:HOST:PORT   listen, reply to whoever spoke last      (udp:HOST:PORT is the same)
  udpout:HOST:PORT  send to HOST:PORT, hear the replies
  tcp:HOST:PORT     connect;   tcpin:HOST:PORT  listen for one client
  /dev/ttyAMA0,921600  /dev/ttyUSB0:57600  /dev/ttyUSB0 (115200)  serial:/dev/ttyUSB0:57600  COM3,57600
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from shiner_uav.link.base import LinkError

DEFAULT_BAUD = 115200
_KINDS = {"udpin": "udpin", "udp": "udpin", "udpout": "udpout", "tcp": "tcp", "tcpout": "tcp", "tcpin": "tcpin"}


@dataclass(frozen=True)
class Endpoint:
    """One parsed connection: kind is udpin|udpout|tcp|tcpin|serial."""

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"{self.device},{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"


def _port(text: str, conn: str) -> int:
    if not text.isdigit() or not (1 <= int(text) <= 65535):
        raise LinkError(f"bad port {text!r} in connection string {conn!r} (expected 1-65535)")
    return int(text)


def _baud(text: str, conn: str) -> int:
    if not text.isdigit() or int(text) <= 0:
        raise LinkError(f"bad baud rate {text!r} in connection string {conn!r}")
    return int(text)


def parse_connection(conn: str) -> Endpoint:
    """Parse a pymavlink connection string; LinkError naming the string if it is malformed."""
    text = conn.strip()
    if not text:
        raise LinkError("empty connection string")
    scheme, sep, rest = text.partition(":")
    scheme = scheme.lower()
    if sep and scheme in _KINDS:
        rest = rest[2:] if rest.startswith("//") else rest
        host, sep2, port = rest.rpartition(":")
        if not sep2:
            raise LinkError(f"connection string {conn!r} needs HOST:PORT after {scheme}:")
        host = host.strip("[]")
        kind = _KINDS[scheme]
        if not host:
            if kind in ("udpout", "tcp"):
                raise LinkError(f"connection string {conn!r} needs a host to send to")
            host = "0.0.0.0"
        return Endpoint(kind=kind, host=host, port=_port(port, conn))
    if sep and scheme == "serial":
        rest = rest[2:] if rest.startswith("//") else rest
        text = rest
    return _parse_serial(text, conn)


def _parse_serial(text: str, conn: str) -> Endpoint:
    match = re.fullmatch(r"(?P<dev>.+?)(?:[,:](?P<baud>[^,:]*))?", text)
    if match is None or not match.group("dev"):
        raise LinkError(f"cannot parse connection string {conn!r}")
    device, baud = match.group("dev"), match.group("baud")
    if not (device.startswith("/") or re.fullmatch(r"COM\d+", device, re.IGNORECASE)):
        raise LinkError(f"unknown connection string {conn!r} (expected udpin:/udpout:/tcp:/tcpin:HOST:PORT "
                        f"or a serial device like /dev/ttyUSB0,57600)")
    return Endpoint(kind="serial", device=device, baud=_baud(baud, conn) if baud is not None else DEFAULT_BAUD)


def mavsdk_url(endpoint: Endpoint) -> str:
    """The MAVSDK connection URL for an endpoint (udpin://, udpout://, tcpout://, tcpin://, serial://)."""
    if endpoint.kind == "serial":
        return f"serial://{endpoint.device}:{endpoint.baud}"
    scheme = {"udpin": "udpin", "udpout": "udpout", "tcp": "tcpout", "tcpin": "tcpin"}[endpoint.kind]
    return f"{scheme}://{endpoint.host}:{endpoint.port}"
