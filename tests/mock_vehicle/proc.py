"""Start `mock-vehicle` as a real process for integration tests, and always stop it."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from typing import Iterator

FAST = [  # the boot timeline 20 times shorter (the EKF uses the GPS at 2 s instead of 40 s)
    "--param", "MOCK_BOOT_SCALE=0.05",
]


class MockProcess:
    """A running mock-vehicle; stdout/stderr captured."""

    def __init__(self, args: list[str]) -> None:
        self.args = [sys.executable, "-m", "mock_vehicle.cli", *args]
        self.proc = subprocess.Popen(self.args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     env={**os.environ, "PYTHONUNBUFFERED": "1"})
        self.stdout: list[str] = []
        self.stderr: list[str] = []
        self._ready = threading.Event()
        threading.Thread(target=self._pump, args=(self.proc.stdout, self.stdout, True), daemon=True).start()
        threading.Thread(target=self._pump, args=(self.proc.stderr, self.stderr, False), daemon=True).start()

    def _pump(self, stream, sink: list[str], watch: bool) -> None:
        for line in stream:
            sink.append(line.rstrip("\n"))
            if watch and "ready" in line:
                self._ready.set()

    def wait_ready(self, timeout_s: float = 15.0) -> None:
        """Block until the ready line; raise with stderr if the process died."""
        deadline = time.monotonic() + timeout_s
        while not self._ready.wait(0.05):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                time.sleep(0.1)
                raise RuntimeError(f"mock-vehicle not ready (rc={self.proc.poll()}): {' | '.join(self.stderr)}")

    def stop(self) -> int:
        """SIGTERM, then SIGKILL after 5 s; returns the exit status."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        return self.proc.returncode


@contextlib.contextmanager
def mock_vehicle(*args: str) -> Iterator[MockProcess]:
    """Run mock-vehicle with args until the block ends."""
    proc = MockProcess(list(args))
    try:
        proc.wait_ready()
        yield proc
    finally:
        proc.stop()
