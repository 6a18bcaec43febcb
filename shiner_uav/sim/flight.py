"""The simulator with what flying does to a step: the agent's setpoint limits and the vehicle's response.

The ideal simulator (shiner_uav.sim.simulator) moves each agent by its rule
displacement exactly. A flying agent does not: it turns the displacement into
a velocity setpoint (displacement / dt, limited in speed and in change per step,
kept inside the fence: shiner_uav.agent.controller, the very functions the live
agent calls) and holds it for dt, and the autopilot follows that setpoint with
a lag, limited in speed and acceleration (ArduCopter GUIDED takes its limits
from WPNAV_SPEED / WPNAV_ACCEL, ArduCopter/mode_guided.cpp pva_control_start;
PX4 from MPC_XY_VEL_MAX / MPC_ACC_HOR). The realised step is the integral of
that motion over dt, and the next step starts from where the vehicle really is,
still moving. So the noise of consecutive steps is partly averaged away and
large steps are cut short. And what an agent knows at its step is a little old:
its own position from the last GLOBAL_POSITION_INT, its neighbours' from their
last state message, its brightness from the last sensor message (`InfoAge`,
half the period of each stream on average); the rule gets those, each vehicle
where it was that long ago. The envelope of `simulate_flown` is the envelope of
what flies.

Positions (north_m, east_m) in the swarm frame; no wall clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shiner_uav.agent.config import FenceConfig, LimitsConfig
from shiner_uav.agent.controller import Fence, limit_horizontal
from shiner_uav.core.fields import Field
from shiner_uav.core.params import RuleParams
from shiner_uav.core.rule import Noise, shiner_step
from shiner_uav.sim.simulator import NoiseSource


@dataclass(frozen=True)
class VehicleResponse:
    """How an autopilot follows a horizontal velocity setpoint: first-order lag tau_s, capped in
    speed and acceleration, integrated in substeps of substep_s (the mock's physics runs at 50 Hz)."""

    tau_s: float = 0.25
    speed_max_mps: float = 5.0
    accel_max_mps2: float = 2.5
    substep_s: float = 0.02

    def __post_init__(self) -> None:
        for name in ("tau_s", "speed_max_mps", "accel_max_mps2", "substep_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"`{name}` must be > 0, got {value}")


@dataclass(frozen=True)
class InfoAge:
    """How old (s) an agent's own position, its neighbours' positions and its sensor value are at a step."""

    own_s: float = 0.0
    neighbour_s: float = 0.0
    sensor_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("own_s", "neighbour_s", "sensor_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"`{name}` must be >= 0, got {value}")

    @classmethod
    def of_rates(cls, position_hz: float, publish_hz: float, sensor_hz: float) -> InfoAge:
        """Mean ages of periodic streams: half a period each."""
        return cls(own_s=0.5 / position_hz, neighbour_s=0.5 / publish_hz, sensor_s=0.5 / sensor_hz)


@dataclass(frozen=True)
class FlightModel:
    """Everything between the vehicles' state and the realised step."""

    dt_s: float
    limits: LimitsConfig
    fence: FenceConfig
    vehicle: VehicleResponse = VehicleResponse()
    age: InfoAge = InfoAge()


def seen_displacement(positions_m: np.ndarray, velocity_ne: np.ndarray, field: Field, params: RuleParams,
                      noise: Noise, age: InfoAge) -> np.ndarray:
    """(N, 2) rule displacements (core.rule, all agents at once) from what each agent knows at its step:
    positions and brightness `age` old (each vehicle where it was, at its current velocity)."""
    own = positions_m - velocity_ne * age.own_s
    seen = positions_m - velocity_ne * age.neighbour_s
    brightness = field.brightness(positions_m - velocity_ne * age.sensor_s)
    if params.effective_weight > 0.0 and len(positions_m) > 1:
        offsets = seen[None, :, :] - own[:, None, :]  # (owner, other, 2)
        near = np.hypot(offsets[..., 0], offsets[..., 1]) <= params.radius_m
        np.fill_diagonal(near, False)
        owner, other = np.nonzero(near)
        pair = offsets[owner, other]
    else:
        owner, pair = np.empty(0, dtype=np.intp), np.empty((0, 2))
    return shiner_step(brightness, owner, pair, params, noise)


def respond(velocity_ne: np.ndarray, setpoint_ne: np.ndarray, vehicle: VehicleResponse,
            duration_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(displacement (N, 2) m, velocity (N, 2) m/s at the end) of vehicles holding `setpoint_ne` for duration_s."""
    v = np.array(velocity_ne, dtype=float).reshape(-1, 2)
    cmd = np.array(setpoint_ne, dtype=float).reshape(-1, 2)
    speed = np.hypot(cmd[:, 0], cmd[:, 1])
    cmd *= np.minimum(1.0, vehicle.speed_max_mps / np.maximum(speed, 1e-12))[:, None]
    moved = np.zeros_like(v)
    substeps = max(1, int(round(duration_s / vehicle.substep_s)))
    h = duration_s / substeps
    for _ in range(substeps):
        acc = (cmd - v) / vehicle.tau_s
        norm = np.hypot(acc[:, 0], acc[:, 1])
        acc *= np.minimum(1.0, vehicle.accel_max_mps2 / np.maximum(norm, 1e-12))[:, None]
        v = v + acc * h
        moved += v * h
    return moved, v


def setpoints(displacement_m: np.ndarray, positions_m: np.ndarray, previous_ne: np.ndarray,
              model: FlightModel, fence: Fence) -> np.ndarray:
    """(N, 2) velocity setpoints the agents send for these displacements (agent.controller's limits and fence)."""
    out = np.empty_like(previous_ne)
    for i in range(len(out)):
        v = limit_horizontal(displacement_m[i] / model.dt_s, previous_ne[i], model.dt_s, model.limits)
        out[i] = fence.shape(positions_m[i], v, model.dt_s, model.limits.speed_max_mps)
    return out


def simulate_flown(start_m: np.ndarray, field: Field, params: RuleParams, steps: int, noise: NoiseSource,
                   model: FlightModel) -> np.ndarray:
    """(steps + 1, N, 2) positions at the start of each step and after the last, as flown.

    The agents start hovering (velocity zero); each step the rule (core, all agents at once)
    gives a displacement from what the agents know, their limits turn it into a setpoint, the
    vehicles follow it for dt_s.
    """
    return simulate_flown_seeds(start_m, field, params, steps, [noise], model)[0]


def simulate_flown_seeds(start_m: np.ndarray, field: Field, params: RuleParams, steps: int,
                         noises: list[NoiseSource], model: FlightModel) -> np.ndarray:
    """(len(noises), steps + 1, N, 2): `simulate_flown` for each noise source, the swarms flown side by side
    (one vehicle-response integration for all of them, which is where the time goes)."""
    runs = len(noises)
    positions = np.repeat(np.array(start_m, dtype=float).reshape(1, -1, 2), runs, axis=0)
    n = positions.shape[1]
    velocity = np.zeros((runs * n, 2))
    commanded = np.zeros((runs, n, 2))
    fence = Fence(model.fence)
    history = np.empty((runs, steps + 1, n, 2))
    history[:, 0] = positions
    for k in range(steps):
        seen_velocity = velocity.reshape(runs, n, 2)
        for r, noise in enumerate(noises):
            displacement = seen_displacement(positions[r], seen_velocity[r], field, params, noise(n), model.age)
            own = positions[r] - seen_velocity[r] * model.age.own_s
            commanded[r] = setpoints(displacement, own, commanded[r], model, fence)
        moved, velocity = respond(velocity, commanded.reshape(-1, 2), model.vehicle, model.dt_s)
        positions = positions + moved.reshape(runs, n, 2)
        history[:, k + 1] = positions
    return history
