"""Field scenarios: the shipped ones load, bad ones fail with the key named, the run files are right."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from shiner_uav.agent.config import agent_config_from_dict
from shiner_uav.config import ConfigError, config_dir
from shiner_uav.field.orchestrator import chunks
from shiner_uav.field.scenario import agent_config_table, dump_toml, load_scenario

try:
    import tomllib
except ImportError:  # pragma: no cover
    import tomli as tomllib

SHIPPED = ["paper-fig2", "quick", "multi-spot", "faults"]


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_scenarios_load_and_make_valid_agent_configs(name: str) -> None:
    sc = load_scenario(name)
    spawn = sc.spec.layout.positions(sc.spec.vehicles)
    assert spawn.shape == (sc.spec.vehicles, 2)
    assert np.all(np.isfinite(spawn))
    d = np.hypot(*(spawn[:, None] - spawn[None]).transpose(2, 0, 1))
    assert np.min(d[~np.eye(len(d), dtype=bool)]) >= sc.spec.layout.min_separation_m
    table = agent_config_table(sc, sc.spec.vehicles)
    cfg = agent_config_from_dict(tomllib.loads(dump_toml(table)))  # written and read back
    assert cfg.rule.dt_s == sc.spec.rule.dt_s
    assert cfg.reference.lat_deg == sc.spec.origin.lat_deg


def test_paper_fig2_is_the_paper_scaled_by_100_m() -> None:
    spec = load_scenario("paper-fig2").spec
    assert (spec.rule.c1, spec.rule.c2_m, spec.rule.radius_m, spec.rule.weight, spec.rule.spacing_m) == (0.1, 10.0, 20.0, 20.0, 8.0)
    assert spec.layout.north_m == (-50.0, 50.0) and spec.layout.east_m == (-50.0, 50.0)
    assert spec.vehicles == 100 and spec.field["kind"] == "cone"
    assert "100 m" in spec.scale


def test_quick_is_six_vehicles() -> None:
    assert load_scenario("quick").spec.vehicles == 6


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "s.toml"
    path.write_text(text)
    return path


def _quick_text() -> str:
    return (config_dir() / "field" / "quick.toml").read_text()


def test_unknown_key_is_named(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="bogus"):
        load_scenario(_write(tmp_path, _quick_text() + "\nbogus = 1\n"))


def test_bad_value_is_named(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="c1"):
        load_scenario(_write(tmp_path, _quick_text().replace("c1 = 0.25", "c1 = -1.0")))


def test_bad_field_kind_is_named(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="field kind"):
        load_scenario(_write(tmp_path, _quick_text().replace('kind = "cone"', 'kind = "blob"')))


def test_agent_override_that_the_agent_rejects_is_an_error(tmp_path: Path) -> None:
    text = _quick_text().replace("speed_max_mps = 6.0", "speed_max_mps = -6.0")
    with pytest.raises(ConfigError, match="speed_max_mps"):
        load_scenario(_write(tmp_path, text))


def test_unknown_name_lists_the_known_ones() -> None:
    with pytest.raises(ConfigError, match="quick"):
        load_scenario("no-such-scenario")


def test_explicit_layout_needs_a_row_per_vehicle(tmp_path: Path) -> None:
    text = _quick_text().replace('kind = "uniform"', 'kind = "explicit"\nspawn_ne_m = [[0.0, 0.0], [5.0, 0.0]]')
    sc = load_scenario(_write(tmp_path, text))
    assert sc.spec.layout.positions(2).tolist() == [[0.0, 0.0], [5.0, 0.0]]
    with pytest.raises(ConfigError, match="spawn_ne_m"):
        sc.spec.layout.positions(3)


def test_crowded_uniform_layout_is_refused() -> None:
    layout = load_scenario("quick").spec.layout
    with pytest.raises(ConfigError, match="do not fit"):
        layout.positions(1000)


def test_dump_toml_round_trips_nested_tables() -> None:
    table = {"a": 1, "b": [1.5, 2.0], "s": 'x"y', "t": {"u": True, "v": {"w": [[1, 2]]}},
             "arr": [{"x": 1}, {"x": 2}], "vehicle": {"3": {"outages": [[1.0, 2.0]]}}}
    assert tomllib.loads(dump_toml(table)) == table


def test_chunks_split_sysids_contiguously() -> None:
    assert chunks(10, 3) == [range(1, 4), range(4, 8), range(8, 11)]
    assert [list(c) for c in chunks(3, 5)] == [[1], [2], [3]]
    assert chunks(6, 1) == [range(1, 7)]
