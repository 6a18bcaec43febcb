"""Battery model and failsafe level detection, on the caller's clock.

The pack is a LiPo of `cells` in series: open-circuit voltage falls from 4.2 V per cell
(full) by 0.9 V over the capacity, faster in the last 10 %, minus an internal-resistance
drop of 1.5 mOhm per cell times the current. Current is the caller's (hover current
scaled with speed and climb, a few amps on the ground).

Levels: ArduPilot (AP_BattMonitor::check_failsafe) goes low / critical when the voltage
stays under BATT_LOW_VOLT / BATT_CRT_VOLT for BATT_LOW_TIMER seconds, or at once when
the remaining capacity is under BATT_LOW_MAH / BATT_CRT_MAH (0 disables a threshold).
PX4 (battery_status warning, BAT_LOW_THR / BAT_CRIT_THR / BAT_EMERGEN_THR) compares the
remaining fraction.
"""

from __future__ import annotations

import math

LEVELS = ("ok", "low", "critical", "emergency")


class Battery:
    """State of charge of one pack."""

    def __init__(self) -> None:
        self.used_mah = 0.0
        self.current_a = 0.0
        self.voltage_v = 0.0

    def update(self, dt_s: float, current_a: float, cells: int, capacity_mah: float) -> None:
        """Draw current_a for dt_s seconds."""
        current = current_a if math.isfinite(current_a) and current_a > 0.0 else 0.0
        self.current_a = current
        self.used_mah += current * max(0.0, dt_s) / 3.6
        frac = self.used_fraction(capacity_mah)
        cells = max(1, int(cells))
        self.voltage_v = max(0.0, cells * (4.2 - 0.9 * frac - 0.6 * max(0.0, frac - 0.9)) - 0.0015 * cells * current)

    def used_fraction(self, capacity_mah: float) -> float:
        """Used share of the capacity, 0..1."""
        return min(1.0, self.used_mah / max(1.0, capacity_mah))

    def remaining_pct(self, capacity_mah: float) -> int:
        """Remaining capacity, whole percent 0..100."""
        return max(0, min(100, round(100.0 * (1.0 - self.used_fraction(capacity_mah)))))


class ArduPilotLevels:
    """BATT_LOW_* / BATT_CRT_* with the BATT_LOW_TIMER debounce on voltage."""

    def __init__(self) -> None:
        self.level = "ok"
        self._low_since: float | None = None
        self._crit_since: float | None = None

    def update(self, now_s: float, battery: Battery, capacity_mah: float, low_volt: float, crt_volt: float,
               low_mah: float, crt_mah: float, timer_s: float) -> str | None:
        """The new level if it got worse now (else None)."""
        remaining_mah = max(1.0, capacity_mah) - battery.used_mah
        v = battery.voltage_v
        crit_v = crt_volt > 0 and v < crt_volt
        low_v = low_volt > 0 and v < low_volt
        self._crit_since = (self._crit_since if self._crit_since is not None else now_s) if crit_v else None
        self._low_since = (self._low_since if self._low_since is not None else now_s) if low_v else None
        critical = (crt_mah > 0 and remaining_mah < crt_mah) or (crit_v and now_s - self._crit_since >= timer_s)
        low = (low_mah > 0 and remaining_mah < low_mah) or (low_v and now_s - self._low_since >= timer_s)
        if critical and self.level in ("ok", "low"):
            self.level = "critical"
            return "critical"
        if low and self.level == "ok":
            self.level = "low"
            return "low"
        return None


class Px4Levels:
    """BAT_LOW_THR / BAT_CRIT_THR / BAT_EMERGEN_THR on the remaining fraction."""

    def __init__(self) -> None:
        self.level = "ok"

    def update(self, battery: Battery, capacity_mah: float, low_thr: float, crit_thr: float, emergency_thr: float) -> str | None:
        """The new level if it got worse now (else None); one step per call."""
        remaining = 1.0 - battery.used_fraction(capacity_mah)
        order = LEVELS.index(self.level)
        for level, threshold in (("low", low_thr), ("critical", crit_thr), ("emergency", emergency_thr)):
            if LEVELS.index(level) > order and remaining < threshold:
                self.level = level
                return level
        return None
