"""Field scenarios: the shipped ones load, bad ones fail with the key named, the run files are right."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from shiner_uav.agent.config import agent_config_from_dict
from shiner_uav.config import ConfigError, config_dir
from shiner_uav.field.hooks import Hooks, all_hooks, missing
from shiner_uav.field.runfiles import RunFiles, chunks, toml_text
from shiner_uav.field.scenario import agent_config_table, load_scenario

try:
    import tomllib
except ImportError:  # pragma: no cover
    import tomli as tomllib

SHIPPED = ["paper-fig2", "quick", "multi-spot", "faults", "bench", "operator", "attack"]
MATRIX = sorted(p.stem for p in (config_dir() / "field" / "faults").glob("*.toml"))


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_scenarios_load_and_make_valid_agent_configs(name: str) -> None:
    sc = load_scenario(name)
    spawn = sc.spec.layout.positions(sc.spec.vehicles)
    assert spawn.shape == (sc.spec.vehicles, 2)
    assert np.all(np.isfinite(spawn))
    d = np.hypot(*(spawn[:, None] - spawn[None]).transpose(2, 0, 1))
    assert np.min(d[~np.eye(len(d), dtype=bool)]) >= sc.spec.layout.min_separation_m
    table = agent_config_table(sc, sc.spec.vehicles)
    cfg = agent_config_from_dict(tomllib.loads(toml_text(table)))  # written and read back
    assert cfg.rule.dt_s == sc.spec.rule.dt_s
    if sc.spec.operator.operated and sc.spec.operator.reference == "go":
        assert cfg.reference is None  # the operator's go brings it (issue 9)
    else:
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


def test_toml_text_round_trips_nested_tables() -> None:
    table = {"a": 1, "b": [1.5, 2.0], "s": 'x"y', "t": {"u": True, "v": {"w": [[1, 2]]}},
             "arr": [{"x": 1}, {"x": 2}], "vehicle": {"3": {"outages": [[1.0, 2.0]]}}}
    assert tomllib.loads(toml_text(table)) == table
    assert tomllib.loads(toml_text({"spawn_ne_m": [(np.float64(1.5), np.float64(-2.0))]})) == {"spawn_ne_m": [[1.5, -2.0]]}


@pytest.mark.parametrize("name", MATRIX)
def test_matrix_scenarios_load_and_name_only_vehicles_they_have(name: str) -> None:
    sc = load_scenario(f"faults/{name}")
    assert sc.name == f"faults/{name}"
    assert all(1 <= i <= sc.spec.vehicles for i in sc.spec.named_sysids())
    assert sc.spec.description and sc.spec.must_happen
    if name != "_base":
        assert sc.spec.expect or sc.spec.faults.inject, "a fault row states what must happen"
    table = agent_config_table(sc, sc.spec.vehicles)
    agent_config_from_dict(tomllib.loads(toml_text(table)))


def test_a_scenario_extends_another_key_by_key(tmp_path: Path) -> None:
    (tmp_path / "base.toml").write_text(_quick_text())
    (tmp_path / "child.toml").write_text('extends = "base"\nsteps = 3\n[rule]\nc1 = 0.5\n')
    spec = load_scenario(tmp_path / "child.toml").spec
    assert spec.steps == 3 and spec.rule.c1 == 0.5 and spec.rule.c2_m == 2.0 and spec.vehicles == 6
    (tmp_path / "loop.toml").write_text('extends = "loop"\n')
    with pytest.raises(ConfigError, match="circle"):
        load_scenario(tmp_path / "loop.toml")


def test_hooks_a_scenario_needs_are_named() -> None:
    assert missing(load_scenario("faults/link-cut").spec, Hooks()) == ["mock fault `outages`"]
    assert missing(load_scenario("faults/zenoh-dead").spec, Hooks()) == ["agent flag --fault-bus-rx-loss"]
    assert missing(load_scenario("faults/clock-offset").spec, all_hooks()) == []
    assert missing(load_scenario("faults/agent-kill").spec, Hooks()) == []


def _files(name: str, hooks: Hooks, tmp_path: Path) -> RunFiles:
    sc = load_scenario(name)
    return RunFiles(scenario=sc, out=tmp_path, vehicles=sc.spec.vehicles, steps=sc.spec.steps, seed=1,
                    autopilot="ardupilot", backend="pymavlink", swarm="s", base_port=20000, hooks=hooks,
                    zenoh=sc.spec.zenoh, router_port=7447)


def test_boot_scale_is_passed_only_when_it_is_not_1_and_the_mock_knows_it(tmp_path: Path) -> None:
    assert "MOCK_BOOT_SCALE=0.05" in _files("faults/_base", all_hooks(), tmp_path).mock_argv(0)
    assert not any("MOCK_BOOT_SCALE" in a for a in _files("faults/_base", Hooks(), tmp_path).mock_argv(0))
    assert not any("MOCK_BOOT_SCALE" in a for a in _files("quick", all_hooks(), tmp_path).mock_argv(0))


def test_agent_argv_carries_the_fault_flags_and_go_when_the_agent_has_them(tmp_path: Path) -> None:
    files = _files("faults/clock-offset", all_hooks(), tmp_path)
    argv = files.agent_argv(2)
    assert argv[argv.index("--fault-clock-offset-s") + 1] == "5" and "--fault-bus-rx-loss" not in argv
    assert "--fault-clock-offset-s" not in files.agent_argv(1)
    # the operator's path: wait for the go, the run length only a backstop, unsigned said explicitly
    assert argv[argv.index("--go") + 1] == "operator" and "--steps" not in argv and "--insecure" in argv
    assert float(argv[argv.index("--duration") + 1]) == (30 + 20) * 1.0 + 30.0
    legacy = _files("faults/clock-offset", Hooks(), tmp_path).agent_argv(2)  # an agent without --go
    assert "--go" not in legacy and legacy[legacy.index("--steps") + 1] == "30" and "--insecure" not in legacy
    dead = _files("faults/zenoh-dead", all_hooks(), tmp_path).agent_argv(3)
    assert dead[dead.index("--fault-bus-rx-loss") + 1] == "1"
    # a dead bus carries no go: those agents take off on their own and end after their steps
    assert dead[dead.index("--go") + 1] == "now" and dead[dead.index("--steps") + 1] == "30"
    router = _files("faults/zenoh-router", all_hooks(), tmp_path)
    assert "--zenoh-config" in router.agent_argv(1)
    router.write_inputs(np.zeros((4, 2)))
    client = (tmp_path / "zenoh-client.json5").read_text()
    assert '"client"' in client and "tcp/127.0.0.1:7447" in client and '"exit_on_failure": false' in client


def test_the_agent_accepts_the_argv_the_field_test_gives_it(tmp_path: Path) -> None:
    from shiner_uav.cli import main as cli_main  # noqa: F401 - the parser is what is checked
    import argparse

    from shiner_uav.commands import agent as agent_cmd
    from shiner_uav.field.hooks import probe

    files = _files("faults/link-cut", probe(), tmp_path)
    parser = argparse.ArgumentParser()
    agent_cmd.register(parser.add_subparsers(dest="cmd"))
    argv = files.agent_argv(1)
    parser.parse_args(argv[argv.index("agent"):])  # no unknown flag


def test_chunks_split_sysids_contiguously() -> None:
    assert chunks(10, 3) == [range(1, 4), range(4, 8), range(8, 11)]
    assert [list(c) for c in chunks(3, 5)] == [[1], [2], [3]]
    assert chunks(6, 1) == [range(1, 7)]
