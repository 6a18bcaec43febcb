"""Is the sensor stuck? A reading exactly unchanged while the vehicle flew several metres is.

A stuck sensor still sends: NAMED_VALUE_FLOAT keeps coming, fresh, with one value (a frozen driver, a
Lua script whose reading failed and repeats the last). A real light sensor's noise changes its last
digits from one reading to the next, and the field changes along a flight of metres: the same value
to the last bit over `health.sensor_stuck_m` of horizontal travel, in at least MIN_READINGS readings,
is not a measurement. A vehicle that sits still (in the darkest spot) may read one value for ever: it
has not moved, so it is not judged. A field with flat regions, or a coarse sensor, reads exactly the
same while moving too: `sensor_stuck_m = 0` turns the check off.

Pure: fed the vehicle state on every tick, keeps the reading's value and where it was first read.
"""

from __future__ import annotations

import math

from shiner_uav.link.base import VehicleState

MIN_READINGS = 3
_M_PER_DEG = math.pi / 180.0 * 6_378_137.0


class SensorWatch:
    """Tracks the sensor value and the own position where it last changed; `problem` says why it is stuck."""

    def __init__(self, stuck_after_m: float) -> None:
        self.stuck_after_m = stuck_after_m
        self._reading_s: float | None = None  # receipt time of the last reading seen
        self._value: float | None = None
        self._anchor: tuple[float, float] | None = None  # (lat, lon) where the value was first read
        self._readings = 0
        self.problem: str | None = None

    def update(self, v: VehicleState) -> None:
        """One tick's vehicle state (a new reading is one with a new sensor_time_s)."""
        if self.stuck_after_m <= 0.0 or v.sensor_time_s is None or v.sensor_time_s == self._reading_s:
            return
        self._reading_s = v.sensor_time_s
        value = v.sensor_value
        if value is None or not math.isfinite(value):
            return  # no reading: the staleness check judges that
        position = _position(v)
        if value != self._value:
            self._value, self._anchor, self._readings, self.problem = value, position, 1, None
            return
        self._readings += 1
        if self._anchor is None:
            self._anchor = position
            return
        if position is None or self._readings < MIN_READINGS:
            return
        moved = _distance_m(self._anchor, position)
        if moved >= self.stuck_after_m:
            self.problem = (f"the sensor reads exactly {value!r}, unchanged over {moved:.1f} m "
                            f"({self._readings} readings)")


def _position(v: VehicleState) -> tuple[float, float] | None:
    """Own (lat, lon) when it is a real, plausible position; else None."""
    if v.position_jump_since_s is not None or not (math.isfinite(v.lat_deg) and math.isfinite(v.lon_deg)):
        return None
    if abs(v.lat_deg) < 1e-7 and abs(v.lon_deg) < 1e-7:
        return None
    return v.lat_deg, v.lon_deg


def _distance_m(a: tuple[float, float], b: tuple[float, float]) -> float:
    north = (b[0] - a[0]) * _M_PER_DEG
    east = (b[1] - a[1]) * _M_PER_DEG * math.cos(math.radians(a[0]))
    return math.hypot(north, east)
