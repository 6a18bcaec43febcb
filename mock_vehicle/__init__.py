"""Emulates ArduPilot Copter and PX4 autopilots over real MAVLink."""
