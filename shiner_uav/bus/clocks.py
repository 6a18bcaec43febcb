"""Per-sender clock offsets: the sender's time stamp as a plausibility check, never as a clock.

Drones' companion computers need not agree on the time (a Raspberry Pi without a real-time
clock or NTP on an isolated network can be minutes or years off). So staleness is judged on
the receiver's monotonic receive time, and a sender's time stamp `sent_s` is only compared
with what that sender's clock has said before:

- sample = sent_s - receive_mono_s. For one sender this is (its clock's offset against our
  monotonic clock) minus (the network latency): constant plus jitter.
- The estimate `est` follows the samples' upper envelope: up at once (latency shrinks, or the
  sender's clock steps forward), down only at `drift_sps` (default 1 ms per second: ten times
  a poor crystal, twice NTP's largest slew), so a message held back by an attacker (or stuck
  in a queue) for more than `late_s` is ``late``, whatever the sender's clock reads.
- A sample more than `lead_s` above the estimate is ``early``: a sender's clock cannot run
  ahead of time by more than that between two messages (a forger's made-up stamp is refused
  before any signature check: cheap). After `reanchor_after_s` without an accepted message
  the estimate starts afresh (the sender rebooted, or its clock was stepped while silent).
- The first message from a sender is accepted whatever its offset: the receiver cannot tell
  whose clock is wrong, and refusing would silently drop every neighbour of a companion whose
  clock is off. An offset against the receiver's unix clock above `large_offset_s` is
  counted (``large_offset``, once per sender and episode) and reported by `offsets()`.

Pure: times in, verdicts out; callers pass their clocks' readings (tests use a fake clock).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Hashable


@dataclass(frozen=True)
class ClockWindow:
    """The plausibility window for senders' time stamps (seconds, seconds per second)."""

    late_s: float = 2.0
    lead_s: float = 30.0
    reanchor_after_s: float = 10.0
    drift_sps: float = 1e-3
    large_offset_s: float = 1.0

    def __post_init__(self) -> None:
        for name in ("late_s", "lead_s", "reanchor_after_s", "large_offset_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"`{name}` must be > 0, got {getattr(self, name)}")
        if not 0 <= self.drift_sps < 1:
            raise ValueError(f"`drift_sps` must be in [0, 1), got {self.drift_sps}")


@dataclass
class _Sender:
    est_s: float  # upper envelope of sent_s - receive_mono_s
    last_mono_s: float  # receive time of the last accepted message
    offset_unix_s: float  # sent_s - receive_unix_s of the last accepted message
    large: bool = False


class SenderClocks:
    """The clock offset estimate of every sender heard; `check` then `accept` per message."""

    COUNTERS = ("late", "early", "clock_step", "large_offset")

    def __init__(self, window: ClockWindow | None = None) -> None:
        self.window = window or ClockWindow()
        self.counters: dict[str, int] = dict.fromkeys(self.COUNTERS, 0)
        self._senders: dict[Hashable, _Sender] = {}

    def _estimate(self, entry: _Sender, now_mono_s: float) -> float:
        return entry.est_s - self.window.drift_sps * max(0.0, now_mono_s - entry.last_mono_s)

    def check(self, sender: Hashable, sent_s: float, now_mono_s: float) -> str | None:
        """None if `sent_s` is plausible for `sender` now, else ``late`` or ``early``.

        Changes nothing (the caller counts the rejection and calls `accept` only for
        messages it accepts, after their signature is verified)."""
        entry = self._senders.get(sender)
        if entry is None or now_mono_s - entry.last_mono_s > self.window.reanchor_after_s:
            return None
        sample = sent_s - now_mono_s
        est = self._estimate(entry, now_mono_s)
        if sample < est - self.window.late_s:
            return "late"
        if sample > est + self.window.lead_s:
            return "early"
        return None

    def accept(self, sender: Hashable, sent_s: float, now_mono_s: float, now_unix_s: float) -> None:
        """Fold one accepted message into `sender`'s estimate."""
        w = self.window
        sample = sent_s - now_mono_s
        offset_unix = sent_s - now_unix_s
        entry = self._senders.get(sender)
        if entry is None or now_mono_s - entry.last_mono_s > w.reanchor_after_s:
            if entry is not None and abs(sample - self._estimate(entry, now_mono_s)) > w.late_s:
                self.counters["clock_step"] += 1
            large = entry.large if entry is not None else False
            entry = _Sender(sample, now_mono_s, offset_unix, large)
            self._senders[sender] = entry
        else:
            est = self._estimate(entry, now_mono_s)
            if sample > est + w.late_s:
                self.counters["clock_step"] += 1
            entry.est_s = max(sample, est)
            entry.last_mono_s = now_mono_s
            entry.offset_unix_s = offset_unix
        is_large = abs(offset_unix) > w.large_offset_s
        if is_large and not entry.large:
            self.counters["large_offset"] += 1
        entry.large = is_large

    def offset_s(self, sender: Hashable, now_mono_s: float, now_unix_s: float) -> float | None:
        """`sender`'s clock minus this receiver's unix clock, seconds (less the smallest
        network latency seen), or None if never heard."""
        entry = self._senders.get(sender)
        if entry is None:
            return None
        return self._estimate(entry, now_mono_s) + now_mono_s - now_unix_s

    def offsets(self, now_mono_s: float, now_unix_s: float) -> dict[Hashable, float]:
        """Every sender's `offset_s`."""
        return {s: self.offset_s(s, now_mono_s, now_unix_s) for s in self._senders}  # type: ignore[misc]

    def large_offsets(self) -> list[Hashable]:
        """Senders whose last accepted message was more than `large_offset_s` off our clock."""
        return [s for s, e in self._senders.items() if e.large]

    def forget(self, sender: Hashable) -> None:
        """Drop `sender`'s estimate (its key was revoked or replaced)."""
        self._senders.pop(sender, None)
