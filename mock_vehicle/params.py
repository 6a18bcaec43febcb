"""Parameter tables of the emulated autopilots: name -> (default, MAV_PARAM_TYPE).

ArduPilot names and defaults follow ArduCopter 4.5; PX4 names follow PX4 1.14.
MOCK_* parameters are the emulator's own knobs (ArduPilot SITL has SIM_* for the same).
"""

from __future__ import annotations

import struct

INT8, INT16, INT32, REAL32 = 2, 4, 6, 9

_MOCK: dict[str, tuple[float, int]] = {
    "MOCK_GPS_FIX_S": (2.0, REAL32),  # seconds after boot until the first 3-D fix
    "MOCK_HOVER_A": (18.0, REAL32),  # hover current draw, A
    "MOCK_BATT_CELLS": (3, INT8),  # LiPo cells in series
    "MOCK_TAU_S": (0.25, REAL32),  # velocity-loop lag, s
    "MOCK_WIND_N": (0.0, REAL32),  # steady wind disturbance, m/s
    "MOCK_WIND_E": (0.0, REAL32),
    "MOCK_GUST": (0.0, REAL32),  # gust strength, m/s (1 sigma)
    "MOCK_GPS_NOISE": (0.0, REAL32),  # GPS position noise, m (1 sigma)
    "MOCK_STREAMS": (1, INT8),  # 1: default telemetry streams on at boot; 0: only HEARTBEAT
}

ARDUPILOT: dict[str, tuple[float, int]] = {
    "SYSID_THISMAV": (1, INT16),
    "SYSID_MYGCS": (255, INT16),
    "GUID_TIMEOUT": (3.0, REAL32),
    "WPNAV_SPEED": (500.0, REAL32),
    "WPNAV_SPEED_UP": (250.0, REAL32),
    "WPNAV_SPEED_DN": (150.0, REAL32),
    "WPNAV_ACCEL": (250.0, REAL32),
    "PILOT_SPEED_UP": (250, INT16),
    "PILOT_SPEED_DN": (0, INT16),
    "PILOT_ACCEL_Z": (250, INT16),
    "LAND_SPEED": (50, INT16),
    "LAND_SPEED_HIGH": (0, INT16),
    "LAND_ALT_LOW": (1000, INT16),
    "RTL_ALT": (1500, INT32),
    "RTL_ALT_FINAL": (0, INT32),
    "RTL_LOIT_TIME": (5000, INT32),
    "RTL_SPEED": (0, INT16),
    "DISARM_DELAY": (10, INT8),
    "ARMING_CHECK": (1, INT32),
    "FENCE_ENABLE": (0, INT8),
    "FENCE_TYPE": (7, INT8),
    "FENCE_ACTION": (1, INT8),
    "FENCE_RADIUS": (300.0, REAL32),
    "FENCE_ALT_MAX": (100.0, REAL32),
    "FENCE_MARGIN": (2.0, REAL32),
    "BATT_MONITOR": (4, INT8),
    "BATT_CAPACITY": (3300, INT32),
    "BATT_LOW_VOLT": (10.5, REAL32),
    "BATT_CRT_VOLT": (0.0, REAL32),
    "BATT_LOW_MAH": (0.0, REAL32),
    "BATT_CRT_MAH": (0.0, REAL32),
    "BATT_LOW_TIMER": (10, INT8),
    "BATT_FS_LOW_ACT": (0, INT8),
    "BATT_FS_CRT_ACT": (0, INT8),
    "FS_GCS_ENABLE": (0, INT8),
    "FS_GCS_TIMEOUT": (5.0, REAL32),
    **_MOCK,
}

PX4: dict[str, tuple[float, int]] = {
    "MAV_SYS_ID": (1, INT32),
    "COM_OF_LOSS_T": (1.0, REAL32),
    "COM_OBL_RC_ACT": (0, INT32),
    "COM_DISARM_LAND": (2.0, REAL32),
    "COM_DISARM_PRFLT": (10.0, REAL32),
    "COM_DL_LOSS_T": (10, INT32),
    "NAV_DLL_ACT": (0, INT32),
    "COM_LOW_BAT_ACT": (0, INT32),
    "MIS_TAKEOFF_ALT": (2.5, REAL32),
    "MPC_TKO_SPEED": (1.5, REAL32),
    "MPC_XY_VEL_MAX": (12.0, REAL32),
    "MPC_ACC_HOR": (3.0, REAL32),
    "MPC_ACC_UP_MAX": (4.0, REAL32),
    "MPC_Z_VEL_MAX_UP": (3.0, REAL32),
    "MPC_Z_VEL_MAX_DN": (1.5, REAL32),
    "MPC_LAND_SPEED": (0.7, REAL32),
    "MPC_LAND_ALT1": (10.0, REAL32),
    "RTL_RETURN_ALT": (60.0, REAL32),
    "RTL_DESCEND_ALT": (30.0, REAL32),
    "RTL_LAND_DELAY": (0.0, REAL32),
    "GF_ACTION": (2, INT32),
    "GF_MAX_HOR_DIST": (0.0, REAL32),
    "GF_MAX_VER_DIST": (0.0, REAL32),
    "BAT1_CAPACITY": (5000.0, REAL32),
    "BAT_LOW_THR": (0.15, REAL32),
    "BAT_CRIT_THR": (0.07, REAL32),
    "BAT_EMERGEN_THR": (0.05, REAL32),
    **_MOCK,
}


class ParamStore:
    """Named parameters with MAVLink types; ordered as listed."""

    def __init__(self, table: dict[str, tuple[float, int]], bytewise: bool) -> None:
        self._types = {name: t for name, (_, t) in table.items()}
        self.values: dict[str, float] = {name: float(v) for name, (v, _) in table.items()}
        self.names = list(table)
        self._index = {name: i for i, name in enumerate(self.names)}
        self.bytewise = bytewise  # PX4 packs integers bit-for-bit into the float field

    def __contains__(self, name: str) -> bool:
        return name in self.values

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def type_of(self, name: str) -> int:
        """MAV_PARAM_TYPE of a parameter."""
        return self._types[name]

    def index_of(self, name: str) -> int:
        """Position in the list."""
        return self._index[name]

    def set(self, name: str, value: float) -> float:
        """Store a value (integers rounded); returns the stored value. KeyError if unknown."""
        t = self._types[name]
        if t != REAL32:
            value = float(round(value))
        self.values[name] = float(value)
        return self.values[name]

    def wire_value(self, name: str) -> float:
        """The float to put in PARAM_VALUE.param_value."""
        value = self.values[name]
        if self.bytewise and self._types[name] != REAL32:
            return struct.unpack("<f", struct.pack("<i", int(value)))[0]
        return value

    def from_wire(self, name: str, wire: float, param_type: int) -> float:
        """Decode PARAM_SET.param_value for this parameter."""
        if self.bytewise and param_type in (INT8, INT16, INT32, 1, 3, 5) and self._types[name] != REAL32:
            return float(struct.unpack("<i", struct.pack("<f", wire))[0])
        return float(wire)
