"""Monitors that turn state into failsafe transitions: geofence, ground-station link, EKF.

Each is a small state machine on the caller's clock returning a transition ("breach",
"clear", "lost", "regained", "failsafe") or None; the flavour decides the action.

- Geofence: ArduPilot AC_Fence::check (FENCE_TYPE bit 1 max altitude FENCE_ALT_MAX,
  bit 2 circle FENCE_RADIUS around home), PX4 geofence (GF_MAX_HOR_DIST, GF_MAX_VER_DIST).
- Link: ArduPilot failsafe_gcs_check (FS_GCS_TIMEOUT since the last heartbeat of the
  ground station), PX4 commander data-link loss (COM_DL_LOSS_T).
- EKF: ArduCopter ekf_check.cpp, EKF_CHECK_ITERATIONS_MAX (10) failed checks at 10 Hz
  while the filter is not navigating (no relative or absolute horizontal position).
"""

from __future__ import annotations


class FenceMonitor:
    """Circle (horizontal distance from home) and ceiling (height above home) fence."""

    def __init__(self) -> None:
        self.breached = False
        self.kind = ""

    def check(self, dist_m: float, alt_m: float, radius_m: float | None, ceiling_m: float | None) -> tuple[str, str] | None:
        """("breach", kind) or ("clear", kind) on a change; radius/ceiling None or <= 0 are off."""
        kind = ""
        if radius_m is not None and radius_m > 0 and dist_m > radius_m:
            kind = "circle"
        elif ceiling_m is not None and ceiling_m > 0 and alt_m > ceiling_m:
            kind = "ceiling"
        if kind and not self.breached:
            self.breached, self.kind = True, kind
            return "breach", kind
        if not kind and self.breached:
            self.breached = False
            return "clear", self.kind
        return None


class LinkMonitor:
    """Heartbeats of the peers; lost when the watched peers fall silent for the timeout."""

    def __init__(self) -> None:
        self.heard_s: dict[tuple[int, int], float] = {}
        self.lost = False

    def heard(self, src: tuple[int, int], now_s: float) -> None:
        """A HEARTBEAT from (sysid, compid)."""
        self.heard_s[src] = now_s

    def last_heard_s(self, watched: list[tuple[int, int]] | None = None, sysid: int | None = None) -> float | None:
        """Latest heartbeat time of the watched peers (or of any component of sysid); None if never."""
        times = [t for src, t in self.heard_s.items() if (watched and src in watched) or (sysid is not None and src[0] == sysid)]
        return max(times) if times else None

    def check(self, now_s: float, last_s: float | None, timeout_s: float) -> tuple[str, float] | None:
        """("lost", age) or ("regained", age) on a change; nothing before the first heartbeat."""
        if last_s is None:
            return None
        age = now_s - last_s
        if age > timeout_s and not self.lost:
            self.lost = True
            return "lost", age
        if age <= timeout_s and self.lost:
            self.lost = False
            return "regained", age
        return None


class EkfMonitor:
    """ArduCopter ekf_check: 10 failed checks at 10 Hz while not navigating -> EKF failsafe."""

    PERIOD_S = 0.1
    ITERATIONS = 10

    def __init__(self) -> None:
        self.fail_count = 0
        self.in_failsafe = False
        self._next_s = 0.0

    def check(self, now_s: float, armed: bool, origin_set: bool, navigating: bool, enabled: bool) -> str | None:
        """"failsafe" once when the check trips, "cleared" when it recovers; else None."""
        if now_s < self._next_s:
            return None
        self._next_s = now_s + self.PERIOD_S
        if not origin_set:
            return None
        if not armed or not enabled:
            self.fail_count = 0
            if self.in_failsafe:
                self.in_failsafe = False
                return "cleared"
            return None
        if not navigating:
            self.fail_count = min(self.fail_count + 1, self.ITERATIONS)
            if self.fail_count >= self.ITERATIONS and not self.in_failsafe:
                self.in_failsafe = True
                return "failsafe"
            return None
        self.fail_count = max(0, self.fail_count - 1)
        if self.fail_count == 0 and self.in_failsafe:
            self.in_failsafe = False
            return "cleared"
        return None
