"""The pure per-step maths and the configuration's validation."""

from __future__ import annotations

import msgspec
import numpy as np
import pytest

from shiner_uav.agent.config import FenceConfig, LimitsConfig, SensorConfig, agent_config_from_dict
from shiner_uav.agent.controller import (
    BrightnessMap,
    Fence,
    layer_vertical_mps,
    limit_horizontal,
    own_ned_m,
    rule_displacement,
    step_setpoint,
)
from shiner_uav.config import ConfigError, config_dir, load_toml
from shiner_uav.core.geodesy import GeoPoint, ned_to_geodetic
from shiner_uav.core.params import RuleParams
from shiner_uav.core.randomness import agent_rng
from shiner_uav.core.rule import Noise, draw_noise, shiner_step

PARAMS = RuleParams(c1=0.1, c2_m=1.0, radius_m=10.0, weight=20.0, spacing_m=2.0)


def test_own_position_from_global_position_in_the_swarm_frame():
    ref = GeoPoint(lat_deg=47.0, lon_deg=8.0, alt_m=400.0)
    lat, lon, alt = ned_to_geodetic(120.0, -35.0, -15.0, ref)
    n, e, d = own_ned_m(lat, lon, alt, ref)
    assert (n, e, d) == pytest.approx((120.0, -35.0, -15.0), abs=1e-6)


def test_brightness_gain_offset_and_table():
    assert BrightnessMap(SensorConfig(gain=2.0, offset=-1.0))(3.0) == 5.0
    table = BrightnessMap(SensorConfig(table=[[0.0, 0.0], [10.0, 1.0], [20.0, 5.0]]))
    assert table(5.0) == pytest.approx(0.5)
    assert table(15.0) == pytest.approx(3.0)
    assert table(-5.0) == 0.0 and table(99.0) == 5.0  # clamped at the ends


def test_rule_displacement_is_the_core_rule_with_n_equal_1():
    own = np.array([1.0, 2.0])
    others = np.array([[3.0, 2.0], [1.0, 9.0], [40.0, 40.0]])  # the last is beyond r
    noise = draw_noise(agent_rng(3, 1), 1)
    disp, used = rule_displacement(own, 4.0, others, PARAMS, noise)
    assert used.tolist() == [True, True, False]
    expected = shiner_step(np.array([4.0]), np.zeros(2, dtype=np.intp), others[:2] - own, PARAMS, noise)[0]
    np.testing.assert_array_equal(disp, expected)


def test_no_neighbours_is_the_environment_term_alone():
    noise = Noise(speed=np.array([[3.0, 4.0]]), heading=np.array([[0.0, 1.0]]))
    disp, used = rule_displacement(np.zeros(2), 2.0, np.zeros((0, 2)), PARAMS, noise)
    assert used.shape == (0,)
    sigma = PARAMS.c1 * (PARAMS.c2_m + 2.0)
    np.testing.assert_allclose(disp, [0.0, sigma * 5.0], atol=1e-12)  # heading angle(Z) = east


def test_speed_and_acceleration_limits():
    limits = LimitsConfig(speed_max_mps=5.0, accel_max_mps2=2.0)
    v = limit_horizontal(np.array([30.0, 0.0]), np.zeros(2), 1.0, limits)
    np.testing.assert_allclose(v, [2.0, 0.0])  # accel-limited
    v = limit_horizontal(np.array([30.0, 0.0]), np.array([4.5, 0.0]), 1.0, limits)
    np.testing.assert_allclose(v, [5.0, 0.0])  # speed-limited


def test_layer_controller_climbs_and_clamps():
    limits = LimitsConfig(vertical_speed_max_mps=1.5, vertical_gain_per_s=0.5)
    assert layer_vertical_mps(-10.0, -12.0, limits) == pytest.approx(-1.0)  # 2 m low: climb at 1 m/s
    assert layer_vertical_mps(0.0, -20.0, limits) == -1.5
    assert layer_vertical_mps(-12.0, -12.0, limits) == 0.0


def test_circle_fence_slides_along_then_brakes_and_returns_from_outside():
    fence = Fence(FenceConfig(kind="circle", radius_m=50.0, margin_m=2.0))
    inside = fence.shape(np.array([0.0, 0.0]), np.array([3.0, 1.0]), 1.0, 5.0)
    np.testing.assert_allclose(inside, [3.0, 1.0])  # far from the edge: unchanged
    p = np.array([47.0, 0.0])
    v = fence.shape(p, np.array([3.0, 3.0]), 1.0, 5.0)
    assert fence.inside(p + v * 1.0)
    assert v[1] > 2.0 and v[0] < 0.5  # the tangential part survives: it slides
    v = fence.shape(p, np.array([5.0, 0.0]), 1.0, 5.0)
    assert fence.inside(p + v) and abs(v[1]) < 1e-9  # head-on: brakes at the boundary
    out = fence.shape(np.array([60.0, 0.0]), np.array([1.0, 0.0]), 1.0, 5.0)
    assert out[0] < 0 and abs(out[1]) < 1e-9 and np.hypot(*out) <= 5.0 + 1e-9


def test_polygon_fence_keeps_the_setpoint_inside():
    fence = Fence(FenceConfig(kind="polygon", vertices_ne_m=[[0, 0], [0, 100], [100, 100], [100, 0]], margin_m=1.0))
    rng = np.random.default_rng(0)
    for _ in range(300):
        p = rng.uniform(2, 98, size=2)
        v = rng.normal(0, 8, size=2)
        assert fence.inside(p + fence.shape(p, v, 1.0, 10.0) * 1.0)
    out = fence.shape(np.array([-5.0, 50.0]), np.zeros(2), 1.0, 3.0)
    np.testing.assert_allclose(out, [3.0, 0.0], atol=1e-9)


def test_step_setpoint_is_displacement_over_dt():
    noise = draw_noise(agent_rng(1, 1), 1)
    fence = Fence(FenceConfig())
    limits = LimitsConfig(speed_max_mps=100.0, accel_max_mps2=1000.0)
    res = step_setpoint((1.0, 1.0, -12.0), 3.0, np.zeros((0, 2)), PARAMS, noise, 0.5, np.zeros(2), -12.0,
                        limits, fence)
    np.testing.assert_allclose(np.array(res.velocity_ned_mps[:2]) * 0.5, res.displacement_ne_m)
    assert res.velocity_ned_mps[2] == 0.0


def _table():
    table, _ = load_toml(config_dir() / "agent.toml", "agent")
    return table


def test_the_example_config_loads():
    cfg = agent_config_from_dict(_table())
    assert cfg.rule.params().radius_m == 25.0
    assert cfg.setpoint.resend_hz >= 5
    assert cfg.reference is None  # the user sets it, or the operator's go brings it


def test_shipped_layers_are_separated_and_under_the_ceiling_for_every_sysid():
    from shiner_uav.agent.config import BARO_DRIFT_M

    cfg = agent_config_from_dict(_table())
    altitudes = {cfg.layer.altitude_m(sysid) for sysid in range(1, 256)}
    assert max(altitudes) <= cfg.hard_limits.ceiling_m and max(altitudes) == cfg.layer.highest_m()
    gaps = np.diff(sorted(altitudes))
    assert len(altitudes) == cfg.layer.count and min(gaps) > 2 * BARO_DRIFT_M + 1.0
    assert cfg.layer.altitude_m(1) == cfg.layer.base_m == cfg.layer.altitude_m(1 + cfg.layer.count)


@pytest.mark.parametrize("section,key,value,needle", [
    ("rule", "c1", -1.0, "c1"),
    ("rule", "dt_s", 0.0, "dt_s"),
    ("rule", "colour", 1, "colour"),
    ("setpoint", "resend_hz", 2.0, "resend_hz"),
    ("sensor", "source", "telepathy", "source"),
    ("sensor", "name", "MUCH_TOO_LONG_NAME", "name"),
    ("fence", "kind", "polygon", "vertices_ne_m"),
    ("failsafe", "battery_low", "panic", "battery_low"),
    ("limits", "speed_max_mps", "fast", "speed_max_mps"),
    ("reference", "lat_deg", 123.0, "lat_deg"),
    ("layer", "count", -1, "count"),
    ("hard_limits", "ceiling_m", 0.0, "ceiling_m"),
    ("hard_limits", "max_distance_m", "far", "max_distance_m"),
    ("health", "min_satellites", -3, "min_satellites"),
    ("telemetry", "status_rate_hz", 5000.0, "status_rate_hz"),
    ("timeouts", "arm_window_s", 0.0, "arm_window_s"),
    ("run", "duration_s", -5.0, "duration_s"),
    ("link", "signing_key", 7, "signing_key"),
])
def test_bad_config_names_the_key(section, key, value, needle):
    table = _table()
    table.setdefault(section, {"lat_deg": 1.0, "lon_deg": 2.0} if section == "reference" else {})[key] = value
    with pytest.raises(ConfigError) as exc:
        agent_config_from_dict(table, "agent.toml")
    assert needle in str(exc.value) and "\n" not in str(exc.value)


def test_config_roundtrips_through_builtins():
    cfg = agent_config_from_dict(_table())
    assert agent_config_from_dict(msgspec.to_builtins(cfg)) == cfg
