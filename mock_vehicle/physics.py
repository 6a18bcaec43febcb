"""Point-mass multicopter physics, vectorised over every vehicle of a process.

Each vehicle is a 3-D point mass in NED metres relative to the process origin. It
tracks a commanded velocity (plus an optional position target through a P loop)
with a first-order lag, limited in horizontal speed, climb and descent rate and in
horizontal and vertical acceleration (ArduPilot names: WPNAV_SPEED, PILOT_SPEED_UP,
PILOT_SPEED_DN, WPNAV_ACCEL, PILOT_ACCEL_Z). Ground contact stops it at its ground
level; motors off means free fall. Optional wind (a disturbance velocity) and GPS
noise (a first-order Gauss-Markov error) are integrated with the same fixed step.

`Fleet.advance_to(now_s)` integrates in fixed steps of `1 / rate_hz` (>= 50 Hz) up
to `now_s`; calling it again with the same time does nothing, so every autopilot of
a process can call it from its own tick and the fleet still integrates once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

GRAVITY_MPS2 = 9.80665


@dataclass(frozen=True)
class Limits:
    """Motion limits of one vehicle, SI units."""

    speed_xy_mps: float = 5.0  # WPNAV_SPEED
    climb_mps: float = 2.5  # PILOT_SPEED_UP / WPNAV_SPEED_UP
    descent_mps: float = 1.5  # PILOT_SPEED_DN / WPNAV_SPEED_DN
    accel_xy_mps2: float = 2.5  # WPNAV_ACCEL
    accel_z_mps2: float = 2.5  # PILOT_ACCEL_Z
    tau_s: float = 0.25  # velocity-loop lag
    pos_gain_per_s: float = 1.0  # position P gain

    def __post_init__(self) -> None:
        for name in ("speed_xy_mps", "climb_mps", "descent_mps", "accel_xy_mps2", "accel_z_mps2", "tau_s", "pos_gain_per_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"`{name}` must be a positive number, got {value}")


class Fleet:
    """State of N point masses; rows are vehicles. All arrays NED, metres, m/s."""

    def __init__(
        self,
        spawn_ned_m: np.ndarray,
        rate_hz: float = 50.0,
        seed: int = 0,
    ) -> None:
        spawn = np.atleast_2d(np.asarray(spawn_ned_m, dtype=float))
        if spawn.ndim != 2 or spawn.shape[1] != 3 or not np.all(np.isfinite(spawn)):
            raise ValueError("spawn_ned_m must be finite (N, 3)")
        if not (math.isfinite(rate_hz) and rate_hz >= 50.0):
            raise ValueError(f"physics rate_hz must be >= 50, got {rate_hz}")
        n = spawn.shape[0]
        self.n = n
        self.dt_s = 1.0 / rate_hz
        self.time_s: float | None = None
        self.pos = spawn.copy()
        self.vel = np.zeros((n, 3))
        self.accel = np.zeros((n, 3))
        self.ground_down_m = spawn[:, 2].copy()
        self.target_vel = np.zeros((n, 3))
        self.target_pos = np.full((n, 3), np.nan)
        self.motors_on = np.zeros(n, dtype=bool)
        self.speed_xy = np.full(n, 5.0)
        self.climb = np.full(n, 2.5)
        self.descent = np.full(n, 1.5)
        self.accel_xy = np.full(n, 2.5)
        self.accel_z = np.full(n, 2.5)
        self.tau = np.full(n, 0.25)
        self.pos_gain = np.full(n, 1.0)
        self.wind_ned = np.zeros((n, 3))  # disturbance velocity the controller must reject
        self.wind_gust_mps = np.zeros(n)
        self.gps_noise_m = np.zeros(n)
        self.gps_error_ned = np.zeros((n, 3))
        self._gust = np.zeros((n, 3))
        self._rng = np.random.default_rng(seed)

    # -- per-vehicle setters (cheap, no allocation on the hot path) --
    def set_limits(self, i: int, limits: Limits) -> None:
        """Set vehicle i's motion limits."""
        self.speed_xy[i] = limits.speed_xy_mps
        self.climb[i] = limits.climb_mps
        self.descent[i] = limits.descent_mps
        self.accel_xy[i] = limits.accel_xy_mps2
        self.accel_z[i] = limits.accel_z_mps2
        self.tau[i] = limits.tau_s
        self.pos_gain[i] = limits.pos_gain_per_s

    def body(self, i: int) -> Body:
        """A view of row i."""
        return Body(self, i)

    def on_ground(self) -> np.ndarray:
        """(N,) bool: resting on the ground."""
        return self.pos[:, 2] >= self.ground_down_m - 0.02

    def advance_to(self, now_s: float) -> None:
        """Integrate in fixed steps until the fleet time reaches now_s (s)."""
        if self.time_s is None:
            self.time_s = now_s
            return
        steps = int((now_s - self.time_s) / self.dt_s + 1e-9)
        for _ in range(steps):
            self._step(self.dt_s)
        if steps > 0:
            self.time_s += steps * self.dt_s

    def _step(self, dt: float) -> None:
        pos, vel = self.pos, self.vel
        cmd = self.target_vel.copy()
        has_pos = ~np.isnan(self.target_pos)
        if has_pos.any():
            # square-root controller (as AC_PosControl): linear near the target, and no
            # faster than what the acceleration limit can stop in the remaining distance
            err = np.where(has_pos, self.target_pos - pos, 0.0)
            # (the distance covered during the velocity lag is taken off first)
            dist_xy = np.hypot(err[:, 0], err[:, 1])
            lag_xy = np.maximum(dist_xy - np.hypot(vel[:, 0], vel[:, 1]) * self.tau, 0.0)
            speed_xy = np.minimum(self.pos_gain * dist_xy, np.sqrt(1.6 * self.accel_xy * lag_xy))
            scale = speed_xy / np.maximum(dist_xy, 1e-9)
            cmd[:, 0] += err[:, 0] * scale
            cmd[:, 1] += err[:, 1] * scale
            dist_z = np.abs(err[:, 2])
            lag_z = np.maximum(dist_z - np.abs(vel[:, 2]) * self.tau, 0.0)
            speed_z = np.minimum(self.pos_gain * dist_z, np.sqrt(1.6 * self.accel_z * lag_z))
            cmd[:, 2] += np.sign(err[:, 2]) * speed_z
        # speed limits: horizontal norm, climb (negative down) and descent
        speed = np.hypot(cmd[:, 0], cmd[:, 1])
        scale = np.minimum(1.0, self.speed_xy / np.maximum(speed, 1e-9))
        cmd[:, 0] *= scale
        cmd[:, 1] *= scale
        np.clip(cmd[:, 2], -self.climb, self.descent, out=cmd[:, 2])
        # disturbance: the air moves the vehicle until the velocity loop cancels it
        if self.wind_gust_mps.any():
            alpha = dt / 2.0
            self._gust += -alpha * self._gust + math.sqrt(2 * alpha) * self.wind_gust_mps[:, None] * self._rng.standard_normal((self.n, 3))
        disturbance = self.wind_ned + self._gust
        # first-order lag on the velocity error, with acceleration limits
        acc = (cmd - vel) / self.tau[:, None]
        acc_xy = np.hypot(acc[:, 0], acc[:, 1])
        scale = np.minimum(1.0, self.accel_xy / np.maximum(acc_xy, 1e-9))
        acc[:, 0] *= scale
        acc[:, 1] *= scale
        np.clip(acc[:, 2], -self.accel_z, self.accel_z, out=acc[:, 2])
        off = ~self.motors_on
        if off.any():
            acc[off] = 0.0
            acc[off, 2] = GRAVITY_MPS2
            acc[off, :2] = -vel[off, :2] * 0.5  # drag on a falling airframe
        # resting on the ground without lift: no horizontal motion
        resting = (pos[:, 2] >= self.ground_down_m - 1e-6) & (acc[:, 2] >= 0.0) & (vel[:, 2] >= 0.0)
        if resting.any():
            acc[resting, :2] = 0.0
            vel[resting, :2] = 0.0
        vel += acc * dt
        # disturbance rejection: a fraction of the wind shows as a velocity error
        pos += (vel + 0.1 * disturbance * self.motors_on[:, None]) * dt
        self.accel = acc
        # ground contact: no sinking, no sliding
        ground = pos[:, 2] >= self.ground_down_m
        if ground.any():
            pos[ground, 2] = self.ground_down_m[ground]
            grounded_vel = vel[ground]
            grounded_vel[:, 2] = np.minimum(grounded_vel[:, 2], 0.0)
            climbing = grounded_vel[:, 2] < -1e-6
            grounded_vel[~climbing, :2] = 0.0
            vel[ground] = grounded_vel
        if self.gps_noise_m.any():
            beta = dt / 2.0  # 2 s correlation time
            self.gps_error_ned += -beta * self.gps_error_ned + math.sqrt(2 * beta) * self.gps_noise_m[:, None] * self._rng.standard_normal((self.n, 3))


class Body:
    """One vehicle's row of a Fleet, read and commanded by its autopilot."""

    __slots__ = ("fleet", "i")

    def __init__(self, fleet: Fleet, i: int) -> None:
        self.fleet = fleet
        self.i = i

    @property
    def position_ned_m(self) -> tuple[float, float, float]:
        """True position (north, east, down) relative to the process origin, m."""
        p = self.fleet.pos[self.i]
        return float(p[0]), float(p[1]), float(p[2])

    @property
    def velocity_ned_mps(self) -> tuple[float, float, float]:
        """True velocity (north, east, down), m/s."""
        v = self.fleet.vel[self.i]
        return float(v[0]), float(v[1]), float(v[2])

    @property
    def accel_ned_mps2(self) -> tuple[float, float, float]:
        """Last commanded acceleration (north, east, down), m/s^2."""
        a = self.fleet.accel[self.i]
        return float(a[0]), float(a[1]), float(a[2])

    @property
    def gps_error_ned_m(self) -> tuple[float, float, float]:
        """Current GPS noise (north, east, down), m."""
        e = self.fleet.gps_error_ned[self.i]
        return float(e[0]), float(e[1]), float(e[2])

    @property
    def ground_down_m(self) -> float:
        """Ground level (down, m relative to origin) under this vehicle."""
        return float(self.fleet.ground_down_m[self.i])

    @property
    def on_ground(self) -> bool:
        """Resting on the ground."""
        return bool(self.fleet.pos[self.i, 2] >= self.fleet.ground_down_m[self.i] - 0.02)

    def set_motors(self, on: bool) -> None:
        """Motors on (the controller acts) or off (the airframe falls)."""
        self.fleet.motors_on[self.i] = on

    def command(self, vel_ned_mps: tuple[float, float, float], pos_ned_m: tuple[float, float, float] | None = None) -> None:
        """Track vel_ned_mps; with pos_ned_m also steer to that point (NaN components are free)."""
        self.fleet.target_vel[self.i] = vel_ned_mps
        if pos_ned_m is None:
            self.fleet.target_pos[self.i] = np.nan
        else:
            self.fleet.target_pos[self.i] = pos_ned_m

    def set_limits(self, limits: Limits) -> None:
        """Set this vehicle's motion limits."""
        self.fleet.set_limits(self.i, limits)

    def set_environment(self, wind_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0), gust_mps: float = 0.0, gps_noise_m: float = 0.0) -> None:
        """Steady wind disturbance, gust strength (m/s, 1 sigma) and GPS noise (m, 1 sigma)."""
        self.fleet.wind_ned[self.i] = wind_ned_mps
        self.fleet.wind_gust_mps[self.i] = gust_mps
        self.fleet.gps_noise_m[self.i] = gps_noise_m
