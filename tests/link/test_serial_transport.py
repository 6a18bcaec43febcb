"""The pyserial transport on pseudo-terminal pairs: exclusive open, partial writes kept in order,
whole packets dropped when the buffer is full, a hang-up closes the port without spinning, and
the same path (a symlink, as udev gives a USB flight controller) is reopened with backoff."""

from __future__ import annotations

import asyncio
import os
import pty
import time
from pathlib import Path

import pytest

from shiner_uav.link.base import LinkError
from shiner_uav.link.connstr import parse_connection
from shiner_uav.link.serial_transport import SerialTransport


def run(coro, timeout_s: float = 20.0):
    return asyncio.run(asyncio.wait_for(coro, timeout_s))


class Pty:
    """A pty pair; `path` is a symlink to the slave that can be pointed at a new pair."""

    def __init__(self, link: Path) -> None:
        self.link = link
        self.master = self.slave = -1
        self.renew()

    def renew(self) -> None:
        self.master, self.slave = pty.openpty()
        os.set_blocking(self.master, False)
        tmp = self.link.with_suffix(".new")
        tmp.unlink(missing_ok=True)
        tmp.symlink_to(os.ttyname(self.slave))
        tmp.replace(self.link)

    def pull(self) -> None:
        """The cable is pulled: both ends of the pair go away, the path dangles."""
        for fd in (self.master, self.slave):
            if fd >= 0:
                os.close(fd)
        self.master = self.slave = -1

    def read(self) -> bytes:
        try:
            return os.read(self.master, 65536)
        except (BlockingIOError, OSError):
            return b""


def _transport(path: Path, received: list[bytes], **kw) -> SerialTransport:
    return SerialTransport(parse_connection(f"{path},115200"), lambda data, _dgram: received.append(data), **kw)


def test_exclusive_open_refuses_a_second_user(tmp_path):
    async def main():
        p = Pty(tmp_path / "ttyFC")
        first = _transport(p.link, [])
        await first.open()
        try:
            with pytest.raises(LinkError, match="in use by another process"):
                await _transport(p.link, []).open()
        finally:
            await first.close()
            p.pull()
    run(main())


def test_partial_writes_are_finished_in_order_and_full_buffers_drop_whole_packets(tmp_path):
    async def main():
        p = Pty(tmp_path / "ttyFC")
        t = _transport(p.link, [], max_pending_bytes=64 * 1024)
        await t.open()
        try:
            packets = [bytes([65 + k % 26]) * 997 for k in range(400)]  # ~400 KB: far more than the pty holds
            accepted = [k for k, pkt in enumerate(packets) if t.write(pkt)]
            assert t.counters["partial_writes"] >= 1 and t.pending_bytes > 0
            assert 0 < len(accepted) < len(packets) and t.counters["dropped_writes"] == len(packets) - len(accepted)
            got = b""
            end = time.monotonic() + 10
            while len(got) < 997 * len(accepted) and time.monotonic() < end:
                got += p.read()
                await asyncio.sleep(0.005)
            assert got == b"".join(packets[k] for k in accepted)  # whole packets, in order, none cut
            assert t.pending_bytes == 0
        finally:
            await t.close()
            p.pull()
    run(main())


def test_hang_up_closes_without_spinning_and_the_same_path_is_reopened(tmp_path):
    async def main():
        received: list[bytes] = []
        p = Pty(tmp_path / "ttyFC")
        t = _transport(p.link, received, backoff_s=0.1, backoff_max_s=0.8)
        await t.open()
        try:
            os.write(p.master, b"hello")
            await asyncio.sleep(0.2)
            assert b"".join(received) == b"hello"
            cpu0 = time.process_time()
            p.pull()  # the USB flight controller reboots: the device disappears
            await asyncio.sleep(2.0)
            assert not t.is_open and t.counters["errors"] == 1
            assert not t.write(b"lost")  # dropped, counted, no exception
            # backoff 0.1, 0.2, 0.4, 0.8, 0.8 ...: a handful of attempts, never a busy loop
            assert 2 <= t.counters["reopen_attempts"] <= 6
            assert time.process_time() - cpu0 < 0.5
            p.renew()  # it comes back at the same path
            await asyncio.sleep(1.2)
            assert t.is_open and t.counters["reopens"] == 1
            os.write(p.master, b"again")
            assert t.write(b"to-fc")
            await asyncio.sleep(0.2)
            assert b"".join(received) == b"helloagain" and p.read() == b"to-fc"
        finally:
            await t.close()
            p.pull()
    run(main())


def test_missing_device_names_it(tmp_path):
    async def main():
        with pytest.raises(LinkError, match=f"cannot open serial device {tmp_path}/nothing"):
            await _transport(tmp_path / "nothing", []).open()
    run(main())
