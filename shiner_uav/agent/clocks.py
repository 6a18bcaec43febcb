"""The swarm's time: the companion's unix clock corrected to the autopilot's GPS time.

A Raspberry Pi without an RTC or NTP can be seconds (or years) off; every autopilot with a GPS
fix knows the time to a few milliseconds and says so in SYSTEM_TIME.time_unix_usec (0 until
then; ArduPilot AP_RTC, PX4 mavlink SYSTEM_TIME). The agent stamps its bus messages, checks its
neighbours' stamps and aligns its step grid with this corrected time; staleness and the step
schedule themselves run on the monotonic clock. Pure: samples in, offset out.
"""

from __future__ import annotations

import statistics
from collections import deque


class ClockOffset:
    """Median of the last `samples` (autopilot GPS time - companion unix time) differences."""

    def __init__(self, samples: int = 9) -> None:
        self._diffs: deque[float] = deque(maxlen=samples)
        self._last_rx_s: float | None = None
        self._median: float | None = None  # of _diffs, kept with it (read several times a tick)

    def offer_report(self, autopilot_unix_s: float | None, rx_s: float | None, local_unix_now_s: float,
                     mono_now_s: float) -> bool:
        """A vehicle state's SYSTEM_TIME (its unix time and monotonic receipt), once per report;
        True if it was a new sample."""
        if autopilot_unix_s is None or rx_s is None or rx_s == self._last_rx_s:
            return False
        self._last_rx_s = rx_s
        self.offer(autopilot_unix_s, local_unix_now_s - (mono_now_s - rx_s))
        return True

    def offer(self, autopilot_unix_s: float, local_unix_s: float) -> None:
        """One SYSTEM_TIME: the autopilot's unix time and the companion's unix time at its receipt."""
        self._diffs.append(float(autopilot_unix_s) - float(local_unix_s))
        self._median = statistics.median(self._diffs)

    @property
    def offset_s(self) -> float | None:
        """How far the companion's clock is behind GPS time (s; negative: ahead); None if unknown."""
        return self._median

    def swarm_unix(self, local_unix_s: float) -> float:
        """The swarm time for a companion unix time (unchanged while GPS time is unknown)."""
        offset = self._median
        return local_unix_s if offset is None else local_unix_s + offset
