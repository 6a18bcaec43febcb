"""Is a reported own position one the vehicle could have flown to? A jump no copter flies is not used.

A GPS glitch can reach GLOBAL_POSITION_INT as a jump of tens of metres in one report: ArduPilot's EKF
flags it (EKF_STATUS_REPORT EKF_GPS_GLITCHING 0x8000, PX4 ESTIMATOR_STATUS GPS_GLITCH 0x400) but resets
to the GPS when a glitch lasts (AP_NavEKF3_PosVelFusion.cpp, ResetPosition after the innovation gate
fails for too long), and a filter without such a flag reports the jump and nothing else. Both backends
pass each report through a PositionFilter: one farther from the last plausible report than the vehicle
could have flown since (its reported horizontal speed, capped at max_speed_mps, plus slack_mps, over the
time between the reports, plus margin_m for the estimate's own noise) is not used. The position stays at
the last plausible report, so no step and no neighbour ever sees the jump, and the vehicle state says
since when and by how much the reports jumped (the agent holds on that). A report is used again once one
is back within margin_m + drift_mps per second of the last plausible position, dead-reckoned with the
reported velocity; reports that stay consistent with each other but away for reanchor_s are taken as a
real reset of the estimate (by then the agent has landed: timeouts.hold_then_land_s is shorter).

Pure: numbers and the caller's times in, a verdict out; no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

EARTH_RADIUS_M = 6_378_137.0
_M_PER_DEG = math.pi / 180.0 * EARTH_RADIUS_M


@dataclass
class _Fix:
    north_m: float
    east_m: float
    t_s: float
    speed_mps: float


class PositionFilter:
    """Judges each (lat, lon, horizontal velocity, receipt time) report; see the module docstring."""

    def __init__(self, margin_m: float = 5.0, slack_mps: float = 3.0, max_speed_mps: float = 30.0,
                 drift_mps: float = 0.5, reanchor_s: float = 30.0) -> None:
        for name, value in (("margin_m", margin_m), ("slack_mps", slack_mps), ("max_speed_mps", max_speed_mps),
                            ("drift_mps", drift_mps), ("reanchor_s", reanchor_s)):
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value}")
        self.margin_m, self.slack_mps, self.max_speed_mps = margin_m, slack_mps, max_speed_mps
        self.drift_mps, self.reanchor_s = drift_mps, reanchor_s
        self._origin: tuple[float, float, float] | None = None  # (lat, lon, cos lat) of the first report
        self._good: _Fix | None = None  # the last plausible report
        self._ref: tuple[float, float] | None = None  # dead-reckoned last plausible position while suspect
        self._ref_t_s = 0.0
        self._last_bad: _Fix | None = None
        self._run_since_s = 0.0  # rejected reports consistent with each other since
        self.since_s: float | None = None  # reports implausible since (None: the last one was used)
        self.jump_m: float | None = None  # distance of the last implausible report from where it should be
        self.rejected = 0

    def _ne(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """Metres north and east of the first report (equirectangular: exact to 0.1% within 10 km)."""
        if self._origin is None:
            self._origin = (lat_deg, lon_deg, math.cos(math.radians(lat_deg)))
        lat0, lon0, coslat = self._origin
        return (lat_deg - lat0) * _M_PER_DEG, (lon_deg - lon0) * _M_PER_DEG * coslat

    def offer(self, lat_deg: float, lon_deg: float, vn_mps: float, ve_mps: float, now_s: float) -> bool:
        """One report received at now_s; True: use it, False: implausible (keep the last plausible one)."""
        values = (lat_deg, lon_deg, vn_mps, ve_mps, now_s)
        if not all(map(math.isfinite, values)) or (abs(lat_deg) < 1e-7 and abs(lon_deg) < 1e-7):
            return True  # no position at all: the health checks judge that, not this filter
        north, east = self._ne(lat_deg, lon_deg)
        fix = _Fix(north, east, now_s, min(math.hypot(vn_mps, ve_mps), self.max_speed_mps))
        good = self._good
        if good is None:
            self._accept(fix)
            return True
        if self.since_s is None:
            dt = max(0.0, now_s - good.t_s)
            reach = self.margin_m + (max(good.speed_mps, fix.speed_mps) + self.slack_mps) * dt
            jump = math.hypot(north - good.north_m, east - good.east_m)
            if jump <= reach:
                self._accept(fix)
                return True
            self.since_s = self._run_since_s = now_s
            self._ref, self._ref_t_s = (good.north_m, good.east_m), good.t_s
        # suspect: dead-reckon the last plausible position with the reported velocity
        assert self._ref is not None
        dt = max(0.0, now_s - self._ref_t_s)
        scale = min(1.0, self.max_speed_mps / max(1e-9, math.hypot(vn_mps, ve_mps)))
        self._ref = (self._ref[0] + vn_mps * scale * dt, self._ref[1] + ve_mps * scale * dt)
        self._ref_t_s = now_s
        off = math.hypot(north - self._ref[0], east - self._ref[1])
        if off <= self.margin_m + self.drift_mps * (now_s - self.since_s):
            self._accept(fix)
            return True
        bad = self._last_bad
        if bad is not None:
            reach = self.margin_m + (max(bad.speed_mps, fix.speed_mps) + self.slack_mps) * max(0.0, now_s - bad.t_s)
            if math.hypot(north - bad.north_m, east - bad.east_m) > reach:
                self._run_since_s = now_s  # not even consistent with the last rejected report
        self._last_bad = fix
        if now_s - self._run_since_s >= self.reanchor_s:
            self._accept(fix)  # consistent for reanchor_s: the estimate really was reset
            return True
        self.jump_m = off
        self.rejected += 1
        return False

    def _accept(self, fix: _Fix) -> None:
        self._good = fix
        self._ref = None
        self._last_bad = None
        self.since_s = None
        self.jump_m = None
