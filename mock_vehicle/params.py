"""Parameter tables of the emulated autopilots: name -> Spec(default, MAV_PARAM_TYPE, low, high).

ArduPilot names, defaults and ranges follow ArduCopter 4.5's parameter documentation
(@Range in ArduCopter/Parameters.cpp, libraries/AC_WPNav, AC_Fence, AP_BattMonitor,
AP_Arming); PX4 names, defaults, min and max follow PX4 1.14's module.yaml / *_params.c.
MOCK_* parameters are the emulator's own knobs (ArduPilot SITL has SIM_* for the same).

Every parameter has a range: a value outside it (or not finite) is refused and the old
value stays. The autopilots themselves do not refuse out-of-range values over MAVLink
(their ranges are ground-station metadata); the mock is stricter so that a bad value can
never break the vehicle or the encoder (see README, deviations).
"""

from __future__ import annotations

import math
import struct
from typing import NamedTuple

UINT8, INT8, UINT16, INT16, UINT32, INT32, REAL32 = 1, 2, 3, 4, 5, 6, 9
INT_TYPES = (UINT8, INT8, UINT16, INT16, UINT32, INT32)
TYPE_LIMITS = {
    UINT8: (0, 255), INT8: (-128, 127), UINT16: (0, 65535), INT16: (-32768, 32767),
    UINT32: (0, 4294967295), INT32: (-2147483648, 2147483647), REAL32: (-3.4028234e38, 3.4028234e38),
}


class Spec(NamedTuple):
    """One parameter: default, MAV_PARAM_TYPE and the accepted range [low, high]."""

    default: float
    ptype: int
    low: float
    high: float


_MOCK: dict[str, Spec] = {
    "MOCK_BOOT_SCALE": Spec(1.0, REAL32, 0.01, 10.0),  # multiplies every time of the boot timeline
    "MOCK_HOVER_A": Spec(18.0, REAL32, 0.0, 200.0),  # hover current draw, A
    "MOCK_BATT_CELLS": Spec(3, INT8, 1, 14),  # LiPo cells in series
    "MOCK_TAU_S": Spec(0.25, REAL32, 0.02, 5.0),  # velocity-loop lag, s
    "MOCK_WIND_N": Spec(0.0, REAL32, -30.0, 30.0),  # steady wind disturbance, m/s
    "MOCK_WIND_E": Spec(0.0, REAL32, -30.0, 30.0),
    "MOCK_GUST": Spec(0.0, REAL32, 0.0, 20.0),  # gust strength, m/s (1 sigma)
    "MOCK_GPS_NOISE": Spec(0.0, REAL32, 0.0, 50.0),  # GPS position noise, m (1 sigma)
}

ARDUPILOT: dict[str, Spec] = {
    "SYSID_THISMAV": Spec(1, INT16, 1, 255),
    "SYSID_MYGCS": Spec(255, INT16, 1, 255),
    "GUID_TIMEOUT": Spec(3.0, REAL32, 0.1, 5.0),
    "WPNAV_SPEED": Spec(500.0, REAL32, 10.0, 2000.0),  # cm/s
    "WPNAV_SPEED_UP": Spec(250.0, REAL32, 10.0, 1000.0),
    "WPNAV_SPEED_DN": Spec(150.0, REAL32, 10.0, 500.0),
    "WPNAV_ACCEL": Spec(250.0, REAL32, 50.0, 500.0),  # cm/s/s
    "PILOT_SPEED_UP": Spec(250, INT16, 50, 500),
    "PILOT_SPEED_DN": Spec(0, INT16, 0, 500),
    "PILOT_ACCEL_Z": Spec(250, INT16, 50, 500),
    "LAND_SPEED": Spec(50, INT16, 30, 200),
    "LAND_SPEED_HIGH": Spec(0, INT16, 0, 500),
    "LAND_ALT_LOW": Spec(1000, INT16, 100, 10000),
    "RTL_ALT": Spec(1500, INT32, 30, 300000),
    "RTL_ALT_FINAL": Spec(0, INT32, 0, 1000),
    "RTL_LOIT_TIME": Spec(5000, INT32, 0, 60000),
    "RTL_SPEED": Spec(0, INT16, 0, 2000),
    "DISARM_DELAY": Spec(10, INT8, 0, 127),
    "ARMING_CHECK": Spec(1, INT32, 0, 2147483647),
    "FENCE_ENABLE": Spec(0, INT8, 0, 1),
    "FENCE_TYPE": Spec(7, INT8, 0, 15),
    "FENCE_ACTION": Spec(1, INT8, 0, 7),
    "FENCE_RADIUS": Spec(300.0, REAL32, 30.0, 10000.0),
    "FENCE_ALT_MAX": Spec(100.0, REAL32, 10.0, 1000.0),
    "FENCE_MARGIN": Spec(2.0, REAL32, 1.0, 10.0),
    "BATT_MONITOR": Spec(4, INT8, 0, 30),
    "BATT_CAPACITY": Spec(3300, INT32, 0, 1000000),
    "BATT_LOW_VOLT": Spec(10.5, REAL32, 0.0, 100.0),
    "BATT_CRT_VOLT": Spec(0.0, REAL32, 0.0, 100.0),
    "BATT_LOW_MAH": Spec(0.0, REAL32, 0.0, 1000000.0),
    "BATT_CRT_MAH": Spec(0.0, REAL32, 0.0, 1000000.0),
    "BATT_LOW_TIMER": Spec(10, INT8, 0, 120),
    "BATT_FS_LOW_ACT": Spec(0, INT8, 0, 7),
    "BATT_FS_CRT_ACT": Spec(0, INT8, 0, 7),
    "FS_GCS_ENABLE": Spec(0, INT8, 0, 7),
    "FS_GCS_TIMEOUT": Spec(5.0, REAL32, 2.0, 120.0),
    "FS_EKF_ACTION": Spec(1, INT8, 1, 3),  # ekf_check.cpp: 1 Land, 2 AltHold, 3 Land even in Stabilize
    "FS_EKF_THRESH": Spec(0.8, REAL32, 0.0, 1.0),  # 0 disables the EKF failsafe
    **_MOCK,
}

PX4: dict[str, Spec] = {
    "MAV_SYS_ID": Spec(1, INT32, 1, 250),
    "COM_OF_LOSS_T": Spec(1.0, REAL32, 0.0, 60.0),
    "COM_OBL_RC_ACT": Spec(0, INT32, 0, 7),
    "COM_DISARM_LAND": Spec(2.0, REAL32, -1.0, 20.0),
    "COM_DISARM_PRFLT": Spec(10.0, REAL32, -1.0, 20.0),
    "COM_DL_LOSS_T": Spec(10, INT32, 5, 300),
    "NAV_DLL_ACT": Spec(0, INT32, 0, 6),
    "COM_LOW_BAT_ACT": Spec(0, INT32, 0, 3),
    "MIS_TAKEOFF_ALT": Spec(2.5, REAL32, 0.0, 80.0),
    "MPC_TKO_SPEED": Spec(1.5, REAL32, 1.0, 5.0),
    "MPC_XY_VEL_MAX": Spec(12.0, REAL32, 0.0, 20.0),
    "MPC_ACC_HOR": Spec(3.0, REAL32, 2.0, 15.0),
    "MPC_ACC_UP_MAX": Spec(4.0, REAL32, 1.0, 8.0),
    "MPC_Z_VEL_MAX_UP": Spec(3.0, REAL32, 0.5, 8.0),
    "MPC_Z_VEL_MAX_DN": Spec(1.5, REAL32, 0.5, 4.0),
    "MPC_LAND_SPEED": Spec(0.7, REAL32, 0.6, 4.0),
    "MPC_LAND_ALT1": Spec(10.0, REAL32, 0.0, 122.0),
    "RTL_RETURN_ALT": Spec(60.0, REAL32, 0.0, 150.0),
    "RTL_DESCEND_ALT": Spec(30.0, REAL32, 2.0, 100.0),
    "RTL_LAND_DELAY": Spec(0.0, REAL32, -1.0, 300.0),
    "GF_ACTION": Spec(2, INT32, 0, 5),
    "GF_MAX_HOR_DIST": Spec(0.0, REAL32, 0.0, 10000.0),
    "GF_MAX_VER_DIST": Spec(0.0, REAL32, 0.0, 1000.0),
    "BAT1_CAPACITY": Spec(5000.0, REAL32, -1.0, 100000.0),
    "BAT_LOW_THR": Spec(0.15, REAL32, 0.12, 0.5),
    "BAT_CRIT_THR": Spec(0.07, REAL32, 0.05, 0.5),
    "BAT_EMERGEN_THR": Spec(0.05, REAL32, 0.03, 0.5),
    **_MOCK,
}


class ParamError(ValueError):
    """A parameter value that cannot be stored (unknown name, out of range, not finite)."""


def _as_float32(value: float) -> float:
    """value rounded to the nearest float32 (+-inf beyond its range)."""
    try:
        return float(struct.unpack("<f", struct.pack("<f", value))[0])
    except OverflowError:
        return math.copysign(math.inf, value)


def _to_int(value: float) -> int:
    # AP_Param::set_float adds a small rounding term before the cast to the integer type
    return int(value + math.copysign(0.01, value))


class ParamStore:
    """Named parameters with MAVLink types and ranges; ordered as listed."""

    def __init__(self, table: dict[str, Spec], bytewise: bool) -> None:
        self.specs = dict(table)
        self.values: dict[str, float] = {name: float(s.default) for name, s in table.items()}
        self.names = list(table)
        self._index = {name: i for i, name in enumerate(self.names)}
        self.bytewise = bytewise  # PX4 packs integers bit-for-bit into the float field

    def __contains__(self, name: str) -> bool:
        return name in self.values

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def type_of(self, name: str) -> int:
        """MAV_PARAM_TYPE of a parameter."""
        return self.specs[name].ptype

    def index_of(self, name: str) -> int:
        """Position in the list."""
        return self._index[name]

    def check(self, name: str, value: float) -> float:
        """The value as it would be stored; ParamError naming the problem if it cannot be."""
        spec = self.specs.get(name)
        if spec is None:
            raise ParamError(f"unknown parameter {name!r}")
        if not math.isfinite(value):
            raise ParamError(f"{name} must be finite, got {value}")
        if spec.ptype != REAL32:
            value = float(_to_int(value))
        elif _as_float32(spec.low) <= _as_float32(value) <= _as_float32(spec.high):
            # PARAM_SET carries a float32: 0.01 arrives as 0.0099999998, and is still the bound a GCS sent
            return min(max(float(value), spec.low), spec.high)
        if not spec.low <= value <= spec.high:
            raise ParamError(f"{name} must be in [{spec.low:g}, {spec.high:g}], got {value:g}")
        return float(value)

    def set(self, name: str, value: float) -> float:
        """Store a value (integers truncated as AP_Param does); ParamError if refused."""
        stored = self.check(name, value)
        self.values[name] = stored
        return stored

    def wire_value(self, name: str) -> float:
        """The float to put in PARAM_VALUE.param_value."""
        value = self.values[name]
        ptype = self.specs[name].ptype
        if self.bytewise and ptype != REAL32:
            low, high = TYPE_LIMITS[INT32]
            return struct.unpack("<f", struct.pack("<i", max(low, min(high, int(value)))))[0]
        return value

    def from_wire(self, name: str, wire: float, param_type: int) -> float:
        """Decode PARAM_SET.param_value for this parameter (ParamError if it cannot be).

        PX4 (bytewise) refuses a type that differs from the parameter's
        (MavlinkParametersManager: "param types mismatch"); ArduPilot casts whatever comes.
        """
        ptype = self.specs[name].ptype
        if not self.bytewise:
            return float(wire)
        if (ptype == REAL32) != (param_type == REAL32):
            raise ParamError(f"{name}: type {param_type} does not match the parameter's type {ptype}")
        if ptype == REAL32:
            return float(wire)
        try:
            return float(struct.unpack("<i", struct.pack("<f", wire))[0])
        except (struct.error, OverflowError) as exc:
            raise ParamError(f"{name}: cannot decode {wire!r}: {exc}") from None
