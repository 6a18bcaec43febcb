"""The serial transport: a flight controller on a UART or USB port, through pyserial.

- Opened exclusively (pyserial's flock), raw, non-blocking, at the endpoint's baud rate.
- Read on the event loop with add_reader; nothing polls.
- Writes never block: what the kernel does not take at once waits in a bounded buffer that
  add_writer drains in order (a partial write keeps the rest of the packet); beyond
  `max_pending_bytes` new packets are dropped (counted), never parts of one.
- A read or write error, a hang-up (EOF on a pty, EIO when the master closes) or a USB flight
  controller rebooting (the device node disappears) closes the port at once (no reader is left
  registered on a dead descriptor, so nothing spins) and reopens the same path with backoff
  (`backoff_s` doubling up to `backoff_max_s`). Whether to resume is the agent's decision: its
  lifecycle sees the heartbeat come back and checks that it is still in control.
"""

from __future__ import annotations

import asyncio
import logging
import os
from typing import Any

from shiner_uav.link.base import LinkError
from shiner_uav.link.connstr import Endpoint
from shiner_uav.link.transport import OnData, Transport

log = logging.getLogger(__name__)


class SerialTransport(Transport):
    """A serial device (or pty) via pyserial; see the module docstring. Counters in `counters`."""

    def __init__(self, endpoint: Endpoint, on_data: OnData, *, backoff_s: float = 0.25,
                 backoff_max_s: float = 4.0, max_pending_bytes: int = 65536) -> None:
        self.endpoint = endpoint
        self._on_data = on_data
        self.backoff_s = backoff_s
        self.backoff_max_s = backoff_max_s
        self.max_pending_bytes = max_pending_bytes
        self._serial: Any = None
        self._fd: int | None = None
        self._pending = bytearray()
        self._writer_registered = False
        self._reopen: asyncio.TimerHandle | None = None
        self._delay_s = backoff_s
        self._closed = False
        self._loop: asyncio.AbstractEventLoop | None = None
        self.dropped_writes = 0
        self.counters: dict[str, int] = {"read_bytes": 0, "written_bytes": 0, "partial_writes": 0,
                                         "dropped_writes": 0, "errors": 0, "reopen_attempts": 0, "reopens": 0}
        self.last_error = ""

    @property
    def is_open(self) -> bool:
        return self._fd is not None

    async def open(self) -> None:
        """Open the port; LinkError naming the device if it cannot be opened (or is in use)."""
        self._loop = asyncio.get_running_loop()
        self._closed = False
        self._open_port()

    def _open_port(self) -> None:
        import serial

        ep = self.endpoint
        port = serial.Serial(baudrate=ep.baud, timeout=0, write_timeout=0, exclusive=True)
        port.port = ep.device
        try:
            port.open()
        except (serial.SerialException, OSError, ValueError) as exc:
            text = str(exc)
            if "lock" in text.lower():
                text = f"in use by another process (exclusive open failed: {text})"
            raise LinkError(f"cannot open serial device {ep.device}: {text}") from None
        self._serial = port
        self._fd = port.fileno()
        assert self._loop is not None
        self._loop.add_reader(self._fd, self._readable)

    # ------------------------------------------------------------------ input
    def _readable(self) -> None:
        fd = self._fd
        if fd is None:
            return
        try:
            data = os.read(fd, 4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self._lost(f"read error: {exc.strerror or exc}")
            return
        if not data:
            self._lost("hang-up (end of file)")
            return
        self.counters["read_bytes"] += len(data)
        self._on_data(data, False)

    # ------------------------------------------------------------------ output
    def write(self, data: bytes) -> bool:
        """Queue `data` whole; False (counted) when the port is closed or the buffer is full."""
        fd = self._fd
        if fd is None or (self._pending and len(self._pending) + len(data) > self.max_pending_bytes):
            self.dropped_writes += 1
            self.counters["dropped_writes"] += 1
            return False
        if self._pending:
            self._pending += data
            return True
        try:
            n = os.write(fd, data)
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError as exc:
            self._lost(f"write error: {exc.strerror or exc}")
            self.dropped_writes += 1
            self.counters["dropped_writes"] += 1
            return False
        self.counters["written_bytes"] += n
        if n < len(data):
            self.counters["partial_writes"] += 1
            self._pending += data[n:]
            self._watch_writable()
        return True

    def _watch_writable(self) -> None:
        if not self._writer_registered and self._fd is not None and self._loop is not None:
            self._loop.add_writer(self._fd, self._flush)
            self._writer_registered = True

    def _flush(self) -> None:
        fd = self._fd
        if fd is None:
            return
        while self._pending:
            try:
                n = os.write(fd, self._pending)
            except (BlockingIOError, InterruptedError):
                return  # still full: wait for the next writable callback
            except OSError as exc:
                self._lost(f"write error: {exc.strerror or exc}")
                return
            self.counters["written_bytes"] += n
            del self._pending[:n]
        if self._writer_registered and self._loop is not None:
            self._loop.remove_writer(fd)
            self._writer_registered = False

    @property
    def pending_bytes(self) -> int:
        """Bytes accepted by write() that the port has not taken yet."""
        return len(self._pending)

    # ------------------------------------------------------------------ loss and reopening
    def _release(self) -> None:
        fd, port = self._fd, self._serial
        self._fd = self._serial = None
        if fd is not None and self._loop is not None:
            self._loop.remove_reader(fd)
            if self._writer_registered:
                self._loop.remove_writer(fd)
        self._writer_registered = False
        self._pending.clear()  # a packet cut in half must not open the next connection
        if port is not None:
            try:
                port.close()
            except Exception:  # the device may be gone already
                pass

    def _lost(self, reason: str) -> None:
        if self._fd is None:
            return
        self.counters["errors"] += 1
        self.last_error = reason
        log.warning("serial %s: %s; reopening", self.endpoint.device, reason)
        self._release()
        self._schedule_reopen()

    def _schedule_reopen(self) -> None:
        if self._closed or self._loop is None or self._reopen is not None:
            return
        self._reopen = self._loop.call_later(self._delay_s, self._try_reopen)

    def _try_reopen(self) -> None:
        self._reopen = None
        if self._closed:
            return
        self.counters["reopen_attempts"] += 1
        try:
            self._open_port()
        except LinkError as exc:
            self.last_error = str(exc)
            self._delay_s = min(self.backoff_max_s, self._delay_s * 2.0)
            self._schedule_reopen()
            return
        self.counters["reopens"] += 1
        self._delay_s = self.backoff_s
        log.warning("serial %s reopened", self.endpoint.device)

    async def close(self) -> None:
        self._closed = True
        if self._reopen is not None:
            self._reopen.cancel()
            self._reopen = None
        self._release()

