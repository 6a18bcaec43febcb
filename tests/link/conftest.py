"""Shared helpers for link tests: free UDP ports in this part's range (16000-16999)."""

from __future__ import annotations

import itertools
import os
import socket

import pytest

_counter = itertools.count(16000 + (os.getpid() % 40) * 20)


def free_udp_port() -> int:
    """A UDP port in 16000-16899 that is free right now (16900-16999 are left to mock-vehicle tests)."""
    for _ in range(900):
        port = 16000 + (next(_counter) - 16000) % 900
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            try:
                sock.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    raise RuntimeError("no free UDP port in 16000-16899")


@pytest.fixture
def udp_port() -> int:
    return free_udp_port()
