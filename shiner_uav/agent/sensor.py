"""Local sensor readers (a sensor wired to the companion computer, not to the autopilot).

source "file": the first number in a file (e.g. a sysfs node or a file another process
rewrites); source "command": the first number a command prints. Both poll in the
background; the latest good value and its (clock) time overlay the vehicle state.
"""

from __future__ import annotations

import asyncio
import math
import re
from pathlib import Path

from shiner_uav.agent.config import SensorConfig
from shiner_uav.clock import Clock

_NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|[-+]?(?:nan|inf)", re.IGNORECASE)


def parse_number(text: str) -> float | None:
    """The first finite number in text, else None."""
    match = _NUMBER.search(text)
    if match is None:
        return None
    value = float(match.group(0))
    return value if math.isfinite(value) else None


class LocalSensor:
    """Polls a file or a command every period_s; `value` and `time_s` hold the latest good read."""

    def __init__(self, cfg: SensorConfig, clock: Clock, period_s: float = 0.2) -> None:
        if cfg.source not in ("file", "command"):
            raise ValueError(f"not a local sensor source: {cfg.source!r}")
        self.cfg = cfg
        self.clock = clock
        self.period_s = period_s if cfg.source == "file" else max(period_s, cfg.command_timeout_s)
        self.value: float | None = None
        self.time_s: float | None = None
        self.counters = {"reads": 0, "failures": 0}
        self._task: asyncio.Task | None = None

    async def read_once(self) -> float | None:
        """One read; updates value/time on success."""
        try:
            if self.cfg.source == "file":
                text = Path(self.cfg.path).read_text(encoding="utf-8", errors="replace")[:4096]
            else:
                proc = await asyncio.create_subprocess_exec(
                    *self.cfg.command, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.DEVNULL)
                try:
                    out, _ = await asyncio.wait_for(proc.communicate(), self.cfg.command_timeout_s)
                except asyncio.TimeoutError:
                    proc.kill()
                    await proc.wait()
                    raise OSError("sensor command timed out") from None
                text = out.decode("utf-8", errors="replace")[:4096]
        except OSError:
            self.counters["failures"] += 1
            return None
        value = parse_number(text)
        if value is None:
            self.counters["failures"] += 1
            return None
        self.counters["reads"] += 1
        self.value, self.time_s = value, self.clock.now()
        return value

    def start(self) -> None:
        self._task = asyncio.ensure_future(self._loop())

    async def _loop(self) -> None:
        while True:
            await self.read_once()
            await self.clock.sleep(self.period_s)

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            try:
                await self._task
            except (asyncio.CancelledError, Exception):
                pass
            self._task = None
