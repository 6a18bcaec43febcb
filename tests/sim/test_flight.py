"""The simulator as flown: the agent's own setpoint limits, the autopilot's lag and limits, the realised step."""

from __future__ import annotations

import numpy as np
import pytest

from shiner_uav.agent.config import FenceConfig, LimitsConfig
from shiner_uav.core.fields import ConeField
from shiner_uav.core.params import RuleParams
from shiner_uav.sim.flight import FlightModel, VehicleResponse, respond, simulate_flown, simulate_flown_seeds
from shiner_uav.sim.simulator import per_agent_noise, simulate

PARAMS = RuleParams(c1=0.25, c2_m=2.0, radius_m=15.0, weight=10.0, spacing_m=3.0)
START = np.array([[10.0, 0.0], [0.0, 12.0], [-8.0, -6.0], [5.0, 5.0]])


def test_the_vehicle_lags_and_never_beats_its_speed_and_acceleration_limits() -> None:
    v = VehicleResponse(tau_s=0.25, speed_max_mps=5.0, accel_max_mps2=2.5)
    moved, vel = respond(np.zeros((1, 2)), np.array([[10.0, 0.0]]), v, 1.0)
    assert vel[0, 0] == pytest.approx(2.5, abs=0.01)  # acceleration-limited for the whole second
    assert moved[0, 0] == pytest.approx(1.25, abs=0.05)  # a t^2 / 2
    moved, vel = respond(np.zeros((1, 2)), np.array([[0.0, 10.0]]), v, 10.0)
    assert np.hypot(*vel[0]) <= 5.0 + 1e-9 and vel[0, 1] == pytest.approx(5.0, abs=1e-3)


def test_without_an_acceleration_limit_it_is_a_first_order_lag() -> None:
    v = VehicleResponse(tau_s=0.25, speed_max_mps=100.0, accel_max_mps2=1e6, substep_s=0.001)
    moved, vel = respond(np.zeros((1, 2)), np.array([[4.0, 0.0]]), v, 2.0)
    exact = 4.0 * 2.0 - 4.0 * 0.25 * (1 - np.exp(-2.0 / 0.25))
    assert moved[0, 0] == pytest.approx(exact, rel=1e-3) and vel[0, 0] == pytest.approx(4 * (1 - np.exp(-8)), rel=1e-3)


def test_flying_perfectly_is_the_ideal_simulator() -> None:
    field = ConeField()
    ideal_model = FlightModel(dt_s=1.0, limits=LimitsConfig(speed_max_mps=1e4, accel_max_mps2=1e6),
                              fence=FenceConfig(kind="none"),
                              vehicle=VehicleResponse(tau_s=1e-3, speed_max_mps=1e4, accel_max_mps2=1e9, substep_s=1e-3))
    flown = simulate_flown(START, field, PARAMS, 4, per_agent_noise(7, range(1, 5)), ideal_model)
    ideal = simulate(START, field, PARAMS, 4, per_agent_noise(7, range(1, 5)))
    np.testing.assert_allclose(flown, ideal, atol=0.02)


def test_flown_steps_are_shorter_and_the_seeds_fly_side_by_side_as_alone() -> None:
    field = ConeField()
    model = FlightModel(dt_s=1.5, limits=LimitsConfig(speed_max_mps=6.0, accel_max_mps2=4.0),
                        fence=FenceConfig(kind="circle", center_ne_m=(0.0, 0.0), radius_m=60.0, margin_m=3.0))
    flown = simulate_flown_seeds(START, field, PARAMS, 6, [per_agent_noise(s, range(1, 5)) for s in (1, 2, 3)], model)
    alone = simulate_flown(START, field, PARAMS, 6, per_agent_noise(2, range(1, 5)), model)
    np.testing.assert_allclose(flown[1], alone)
    steps = np.hypot(*np.diff(flown, axis=1).transpose(3, 0, 1, 2))
    assert steps.max() <= 5.0 * 1.5 + 1e-9  # the autopilot's WPNAV_SPEED, not the rule, bounds a step
    first = np.hypot(*(simulate(START, field, PARAMS, 1, per_agent_noise(1, range(1, 5)))[1] - START).T)
    assert np.all(steps[0, 0] < first)  # the first step starts from a hover: the lag takes its toll


def test_what_the_agents_know_at_a_step_is_a_little_old() -> None:
    from shiner_uav.core.rule import draw_noise, shiner_step
    from shiner_uav.sim.flight import InfoAge, seen_displacement
    from shiner_uav.sim.simulator import swarm_step

    field = ConeField()
    noise = draw_noise(np.random.default_rng(5), 4)
    fresh = seen_displacement(START, np.zeros((4, 2)), field, PARAMS, noise, InfoAge())
    np.testing.assert_allclose(fresh, swarm_step(START, field, PARAMS, noise) - START, atol=1e-12)
    moving = np.array([[5.0, 0.0]] * 4)
    old = seen_displacement(START, moving, field, PARAMS, noise, InfoAge(own_s=0.1, neighbour_s=0.1, sensor_s=0.2))
    seen = START - moving * 0.1  # everyone 0.1 s old: the same offsets, the brightness of 0.2 s ago
    expected = swarm_step(seen, field, PARAMS, noise) - seen
    b_old = field.brightness(START - moving * 0.2)
    owner, other = np.nonzero(np.hypot(*(seen[None] - seen[:, None]).transpose(2, 0, 1)) <= 15.0)
    keep = owner != other
    direct = shiner_step(b_old, owner[keep], (seen[other] - seen[owner])[keep], PARAMS, noise)
    np.testing.assert_allclose(old, direct, atol=1e-12)
    assert not np.allclose(old, expected)  # the brightness is older than the positions
    assert InfoAge.of_rates(10.0, 5.0, 5.0) == InfoAge(own_s=0.05, neighbour_s=0.1, sensor_s=0.1)
