"""MAVLink results and commands, and ArduCopter's mode numbers, for the ArduPilot flavour tests."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
FAILED = mavlink.MAV_RESULT_FAILED
SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
TAKEOFF = mavlink.MAV_CMD_NAV_TAKEOFF
GUIDED, LOITER, RTL, LAND, BRAKE, STABILIZE, ALT_HOLD = 4, 5, 6, 9, 17, 0, 2
