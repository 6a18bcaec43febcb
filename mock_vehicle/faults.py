"""Seeded fault injection, configured from TOML (plus command-line flags).

File format (every key optional; times in seconds after the mock started)::

    seed = 7                        # default for --seed
    [all]                           # applies to every vehicle
    loss_rx = 0.05                  # probability a received packet is dropped
    loss_tx = 0.05                  # probability a sent packet is dropped
    latency_s = 0.05                # added one-way delay, both directions
    jitter_s = 0.01                 # uniform extra delay in [0, jitter_s]
    outages = [[10.0, 15.0]]        # link silent both ways in [start, end)
    gps_loss = [[30.0, 35.0]]       # no fix, no position messages
    gps_glitch = [{start_s = 20.0, end_s = 25.0, north_m = 30.0, east_m = 0.0}]
    sensor_dropout = [[40.0, 45.0]] # NAMED_VALUE_FLOAT not sent
    sensor_stuck = [[50.0, 60.0]]   # sensor value frozen
    sensor_nan = [[70.0, 75.0]]     # NAMED_VALUE_FLOAT value NaN
    battery_extra_a = 5.0           # extra current draw, A
    die_at_s = 90.0                 # the vehicle stops answering (and falls)
    reboot_at_s = 60.0              # the autopilot reboots: silent ~3 s (motors off), then boots
                                    # again disarmed in its boot mode, timeline from zero, no home
    [vehicle.3]                     # overrides for sysid 3 (same keys)
    die_at_s = 45.0
"""

from __future__ import annotations

import math
import random
from pathlib import Path
from typing import Any

import msgspec

from shiner_uav.config import ConfigError, decode, load_toml

Window = tuple[float, float]


class Glitch(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A GPS jump of (north_m, east_m) reported during [start_s, end_s)."""

    start_s: float
    end_s: float
    north_m: float = 0.0
    east_m: float = 0.0

    def __post_init__(self) -> None:
        _check_window((self.start_s, self.end_s), "gps_glitch")
        if not (math.isfinite(self.north_m) and math.isfinite(self.east_m)):
            raise ValueError("`gps_glitch` offsets must be finite")


class FaultSpec(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Faults of one vehicle (or of all)."""

    loss_rx: float | None = None
    loss_tx: float | None = None
    latency_s: float | None = None
    jitter_s: float | None = None
    outages: list[tuple[float, float]] | None = None
    gps_loss: list[tuple[float, float]] | None = None
    gps_glitch: list[Glitch] | None = None
    sensor_dropout: list[tuple[float, float]] | None = None
    sensor_stuck: list[tuple[float, float]] | None = None
    sensor_nan: list[tuple[float, float]] | None = None
    battery_extra_a: float | None = None
    die_at_s: float | None = None
    reboot_at_s: float | None = None

    def __post_init__(self) -> None:
        for name in ("loss_rx", "loss_tx"):
            value = getattr(self, name)
            if value is not None and not (0.0 <= value <= 1.0):
                raise ValueError(f"`{name}` must be a probability in [0, 1], got {value}")
        for name in ("latency_s", "jitter_s", "battery_extra_a", "die_at_s", "reboot_at_s"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"`{name}` must be finite and >= 0, got {value}")
        for name in ("outages", "gps_loss", "sensor_dropout", "sensor_stuck", "sensor_nan"):
            for window in getattr(self, name) or []:
                _check_window(window, name)


class FaultFile(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The whole TOML file."""

    seed: int | None = None
    all: FaultSpec = FaultSpec()
    vehicle: dict[str, FaultSpec] = {}


def _check_window(window: Window, name: str) -> None:
    start, end = window
    if not (math.isfinite(start) and math.isfinite(end) and 0.0 <= start < end):
        raise ValueError(f"`{name}` windows must be [start_s, end_s] with 0 <= start < end, got {list(window)}")


def _inside(windows: list[Window], t_s: float) -> bool:
    return any(a <= t_s < b for a, b in windows)


class VehicleFaults:
    """Resolved faults of one vehicle, with its own seeded RNG for packet loss."""

    def __init__(self, spec: FaultSpec, seed: int, sysid: int) -> None:
        self.loss_rx = spec.loss_rx or 0.0
        self.loss_tx = spec.loss_tx or 0.0
        self.latency_s = spec.latency_s or 0.0
        self.jitter_s = spec.jitter_s or 0.0
        self.outages = list(spec.outages or [])
        self.gps_loss = list(spec.gps_loss or [])
        self.gps_glitch = list(spec.gps_glitch or [])
        self.sensor_dropout = list(spec.sensor_dropout or [])
        self.sensor_stuck = list(spec.sensor_stuck or [])
        self.sensor_nan_windows = list(spec.sensor_nan or [])
        self.battery_extra_a = spec.battery_extra_a or 0.0
        self.die_at_s = spec.die_at_s
        self.reboot_at_s = spec.reboot_at_s
        self._rng = random.Random(seed * 1_000_003 + sysid)
        self.any_link_fault = bool(self.loss_rx or self.loss_tx or self.latency_s or self.jitter_s or self.outages)

    def drop_rx(self, t_s: float) -> bool:
        """Drop this received packet (loss or outage)?"""
        if self.outages and _inside(self.outages, t_s):
            return True
        return self.loss_rx > 0.0 and self._rng.random() < self.loss_rx

    def drop_tx(self, t_s: float) -> bool:
        """Drop this sent packet (loss or outage)?"""
        if self.outages and _inside(self.outages, t_s):
            return True
        return self.loss_tx > 0.0 and self._rng.random() < self.loss_tx

    def delay_s(self) -> float:
        """One-way delay for the next packet, s."""
        if self.jitter_s:
            return self.latency_s + self._rng.uniform(0.0, self.jitter_s)
        return self.latency_s

    def gps_lost(self, t_s: float) -> bool:
        """No GPS fix at t_s."""
        return bool(self.gps_loss) and _inside(self.gps_loss, t_s)

    def gps_offset_ne_m(self, t_s: float) -> tuple[float, float]:
        """Reported-position jump at t_s (north, east), m."""
        n = e = 0.0
        for g in self.gps_glitch:
            if g.start_s <= t_s < g.end_s:
                n += g.north_m
                e += g.east_m
        return n, e

    def sensor_dropped(self, t_s: float) -> bool:
        """Sensor silent at t_s."""
        return bool(self.sensor_dropout) and _inside(self.sensor_dropout, t_s)

    def sensor_nan(self, t_s: float) -> bool:
        """Sensor value NaN at t_s."""
        return bool(self.sensor_nan_windows) and _inside(self.sensor_nan_windows, t_s)

    def sensor_stuck_at(self, t_s: float) -> float | None:
        """Start of the stuck window containing t_s, or None."""
        for a, b in self.sensor_stuck:
            if a <= t_s < b:
                return a
        return None


def _merge(base: FaultSpec, over: FaultSpec) -> FaultSpec:
    merged: dict[str, Any] = {}
    for name in FaultSpec.__struct_fields__:
        value = getattr(over, name)
        merged[name] = value if value is not None else getattr(base, name)
    return FaultSpec(**merged)


class FaultPlan:
    """Faults for every vehicle of a process."""

    def __init__(self, file: FaultFile, flags: FaultSpec, seed: int) -> None:
        self.file = file
        self.flags = flags
        self.seed = seed

    def for_vehicle(self, sysid: int) -> VehicleFaults:
        """Resolved faults of one sysid: file [all] < file [vehicle.N] < flags."""
        spec = self.file.all
        if str(sysid) in self.file.vehicle:
            spec = _merge(spec, self.file.vehicle[str(sysid)])
        spec = _merge(spec, self.flags)
        return VehicleFaults(spec, self.seed, sysid)


def load_fault_plan(path: str | Path | None, flags: FaultSpec, seed: int | None) -> FaultPlan:
    """Read a fault TOML file (or none) and combine it with flag overrides."""
    if path is None:
        file = FaultFile()
    else:
        table, resolved = load_toml(path, "mock")
        file = decode(table, FaultFile, str(resolved))
        for key in file.vehicle:
            if not key.isdigit() or not 1 <= int(key) <= 255:
                raise ConfigError(f"{resolved}: [vehicle.{key}] must name a sysid 1-255")
    if seed is None:
        seed = file.seed if file.seed is not None else 0
    return FaultPlan(file, flags, seed)
