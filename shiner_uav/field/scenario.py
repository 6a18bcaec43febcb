"""Field-test scenarios (configs/field/*.toml): who flies where, over which field, with which rule.

A scenario is everything `shiner-uav field` needs to lay out a run: the swarm
reference point, where the vehicles spawn, the brightness field the mock
vehicles' sensors read, the rule and its step period, the agents' config
overrides, the mock's parameters and faults, the field test's own faults and
what must come of them, and the verdict's thresholds (shiner_uav.field.plan).
Positions are (north_m, east_m) in the swarm frame around `origin`.

`extends = "NAME"` starts from another scenario (configs/field/NAME.toml, or a
path relative to this file) and overrides its tables key by key; the fault
matrix's scenarios (configs/field/faults/) share one base this way.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any, Literal

import msgspec
import numpy as np

from shiner_uav.agent.config import FenceConfig, ReferenceConfig, RuleConfig, agent_config_from_dict
from shiner_uav.config import ConfigError, decode, load_toml, require_non_negative, require_positive
from shiner_uav.field.attack import AttackSettings
from shiner_uav.field.operator import OperatorSettings
from shiner_uav.field.plan import FaultPlan, Expectation, VerdictConfig, exit_expectations
from shiner_uav.field_files import field_from_config


class _Struct(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    pass


class Layout(_Struct, kw_only=True):
    """Spawn positions: `uniform` in a box (north_m x east_m, drawn with `seed`), or `explicit` rows.

    min_separation_m: uniform draws are redrawn until every pair is at least this far apart
    (vehicles on the ground need room).
    """

    kind: Literal["uniform", "explicit"] = "uniform"
    north_m: tuple[float, float] = (-10.0, 10.0)
    east_m: tuple[float, float] = (-10.0, 10.0)
    seed: int = 0
    min_separation_m: float = 2.0
    spawn_ne_m: list[tuple[float, float]] = []

    def __post_init__(self) -> None:
        require_non_negative(self, "min_separation_m")
        for name in ("north_m", "east_m"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(f"`{name}` must be two finite numbers, low < high, got {[lo, hi]}")
        if self.kind == "explicit" and not self.spawn_ne_m:
            raise ValueError("`spawn_ne_m` must list [north, east] rows for kind = 'explicit'")
        if not all(math.isfinite(v) for row in self.spawn_ne_m for v in row):
            raise ValueError("`spawn_ne_m` entries must be finite")

    def positions(self, n: int) -> np.ndarray:
        """(n, 2) spawn positions (north_m, east_m) in sysid order."""
        if self.kind == "explicit":
            if n > len(self.spawn_ne_m):
                raise ConfigError(f"layout: {n} vehicles but only {len(self.spawn_ne_m)} `spawn_ne_m` rows")
            return np.array(self.spawn_ne_m[:n], dtype=float)
        rng = np.random.default_rng(self.seed)
        low = np.array([self.north_m[0], self.east_m[0]])
        high = np.array([self.north_m[1], self.east_m[1]])
        area = float(np.prod(high - low))
        if n * math.pi * (self.min_separation_m / 2) ** 2 > 0.5 * area:
            raise ConfigError(
                f"layout: {n} vehicles do not fit {self.min_separation_m} m apart in the spawn box"
            )
        out = np.empty((n, 2))
        for i in range(n):
            for _ in range(10_000):
                p = rng.uniform(low, high)
                if i == 0 or np.min(np.hypot(*(out[:i] - p).T)) >= self.min_separation_m:
                    break
            else:  # pragma: no cover - the area check above makes this unlikely
                raise ConfigError(f"layout: no room for vehicle {i + 1} at min_separation_m")
            out[i] = p
        return out


class MockSettings(_Struct, kw_only=True):
    """How the mock vehicles run: processes, autopilot parameters, boot time scale, rates, faults.

    boot_scale: the mock's MOCK_BOOT_SCALE (1.0: the realistic cold boot, about 40 s until an
    ArduPilot can arm; 0.05: about 2 s). faults: a table written verbatim as the mock's --faults
    TOML file (mock_vehicle's format).
    """

    processes: int = 1
    params: dict[str, float] = {}
    boot_scale: float = 1.0
    sensor_rate_hz: float = 5.0
    record_rate_hz: float = 10.0
    faults: dict[str, Any] = {}

    def __post_init__(self) -> None:
        require_positive(self, "sensor_rate_hz", "record_rate_hz")
        if self.processes < 1:
            raise ValueError(f"`processes` must be >= 1, got {self.processes}")
        if not (math.isfinite(self.boot_scale) and 0.01 <= self.boot_scale <= 10.0):
            raise ValueError(f"`boot_scale` must be in 0.01..10, got {self.boot_scale}")
        if "MOCK_BOOT_SCALE" in self.params:
            raise ValueError("set the boot time scale with `boot_scale`, not `params.MOCK_BOOT_SCALE`")


class FieldTimeouts(_Struct, kw_only=True):
    """Orchestrator timeouts (s): mock readiness, all airborne, landing after the last step, SIGTERM grace.

    takeoff_s counts from the last agent's start to every vehicle swarming, and includes the
    autopilots' boot (about 40 s at boot_scale 1). gcs_land_after_s: a vehicle whose agent is gone
    is landed over its GCS link this long after, as an operator would once it has braked on its
    own setpoint timeout (GUID_TIMEOUT 3 s, COM_OF_LOSS_T 1 s). stall_s: no step for this long
    while swarming ends the flight (0: 10 steps, at least 30 s).
    start_concurrency: at most this many agents at once between process start and arming
    (starting a hundred Python processes at once on two cores starves the ones talking to
    their autopilot: command ACKs arrive late, retries collide).
    """

    ready_s: float = 20.0
    takeoff_s: float = 120.0
    landing_s: float = 180.0
    grace_s: float = 5.0
    gcs_land_after_s: float = 5.0
    stall_s: float = 0.0
    start_concurrency: int = 6

    def __post_init__(self) -> None:
        require_positive(self, "ready_s", "takeoff_s", "landing_s", "grace_s")
        require_non_negative(self, "gcs_land_after_s", "stall_s")
        if self.start_concurrency < 1:
            raise ValueError(f"`start_concurrency` must be >= 1, got {self.start_concurrency}")


class FieldScenario(_Struct, kw_only=True):
    """One field-test scenario as written in configs/field/NAME.toml."""

    description: str = ""
    must_happen: str = ""  # the fault matrix's "expected" column, in words ([[expect]] asserts it)
    scale: str = ""
    origin: ReferenceConfig
    vehicles: int
    steps: int
    seed: int = 1
    autopilot: Literal["ardupilot", "px4"] = "ardupilot"
    backend: Literal["pymavlink", "mavsdk"] = "pymavlink"
    zenoh: Literal["peer", "router"] = "peer"
    layout: Layout = Layout()
    field: dict[str, Any]
    rule: RuleConfig
    fence: FenceConfig = FenceConfig()
    agent: dict[str, Any] = {}
    mock: MockSettings = MockSettings()
    faults: FaultPlan = FaultPlan()
    expect: list[Expectation] = []
    verdict: VerdictConfig = VerdictConfig()
    radii_m: list[float] = []
    envelope_seeds: int = 10
    timeouts: FieldTimeouts = FieldTimeouts()
    operator: OperatorSettings = OperatorSettings()
    attack: AttackSettings | None = None

    def __post_init__(self) -> None:
        if self.attack is not None and not self.operator.operated:
            raise ValueError("`[attack]` needs `operator.mode = \"operator\"` (forged commands against real ones)")
        for name in ("vehicles", "steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"`{name}` must be >= 1, got {getattr(self, name)}")
        if self.envelope_seeds < 0:
            raise ValueError(f"`envelope_seeds` must be >= 0, got {self.envelope_seeds}")
        if self.verdict.convergence == "envelope" and self.envelope_seeds < 1:
            raise ValueError("`verdict.convergence = \"envelope\"` needs `envelope_seeds` >= 1")
        if not all(math.isfinite(r) and r > 0 for r in self.radii_m):
            raise ValueError(f"`radii_m` must be positive, got {self.radii_m}")
        for name in ("dt_s", "rule", "reference", "fence"):
            if name in self.agent:
                raise ValueError(f"`agent.{name}` is set by the scenario itself (use `rule`, `origin`, `fence`)")
        if any(j.action.startswith("router") for j in self.faults.inject) and self.zenoh != "router":
            raise ValueError("`router_kill` / `router_start` injections need zenoh = \"router\"")

    def named_sysids(self) -> set[int]:
        """Vehicles the fault plan and the expectations name (the run must have them)."""
        return self.faults.sysids() | {e.sysid for e in self.expect if e.sysid}

    def exits(self) -> dict[int, Any]:
        """sysid -> its exit expectation (see shiner_uav.field.plan.exit_expectations)."""
        return exit_expectations(self.expect)


class Scenario(msgspec.Struct, frozen=True, kw_only=True):
    """A loaded scenario: name, file, settings and the parsed field."""

    name: str
    path: Path
    spec: FieldScenario
    field: Any


def _locate(name_or_path: str | Path) -> str | Path:
    """NAME or SUB/NAME under configs/field/ (without .toml), else the path as given."""
    from shiner_uav.config import config_dir

    if not Path(name_or_path).suffix:
        named = config_dir() / "field" / f"{name_or_path}.toml"
        if named.is_file():
            return named
    return name_or_path


def load_table(name_or_path: str | Path, _seen: tuple[Path, ...] = ()) -> tuple[dict[str, Any], Path]:
    """A scenario's TOML table with its `extends` chain merged in (the file's own keys win)."""
    table, path = load_toml(_locate(name_or_path), "field")
    base = table.pop("extends", None)
    if base is None:
        return table, path
    if not isinstance(base, str) or not base:
        raise ConfigError(f"{path}: `extends` must name a scenario")
    beside = path.parent / (base if base.endswith(".toml") else base + ".toml")
    target: str | Path = beside if beside.is_file() else base
    resolved = path.resolve()
    if resolved in _seen:
        raise ConfigError(f"{path}: `extends` goes round in a circle")
    base_table, _ = load_table(target, _seen + (resolved,))
    return _merge(base_table, table), path


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load configs/field/NAME.toml (NAME may be a sub-path such as faults/link-cut) or a path;
    ConfigError naming the bad key."""
    table, path = load_table(name_or_path)
    spec = decode(table, FieldScenario, str(path))
    field = field_from_config(spec.field, where=f"{path}: [field]", base_dir=path.parent)
    scenario = Scenario(name=scenario_name(path), path=path, spec=spec, field=field)
    agent_config_table(scenario, spec.vehicles)  # the agent config it makes must validate too
    return scenario


def scenario_name(path: Path) -> str:
    """A scenario's name: its path under configs/field/ without .toml (faults/link-cut), else the file's stem."""
    from shiner_uav.config import config_dir

    try:
        return path.resolve().relative_to((config_dir() / "field").resolve()).with_suffix("").as_posix()
    except ValueError:
        return path.stem


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def agent_config_table(scenario: Scenario, vehicles: int) -> dict[str, Any]:
    """The agent TOML table for this scenario, validated as an AgentConfig. With an operator whose
    go brings the reference point (`operator.reference = "go"`) the agents are given none."""
    spec = scenario.spec
    base = {} if spec.operator.operated and spec.operator.reference == "go" else {
        "reference": msgspec.to_builtins(spec.origin)}
    table = _merge(
        {
            **base,
            "rule": msgspec.to_builtins(spec.rule),
            "fence": msgspec.to_builtins(spec.fence),
            "timeouts": {"wait_swarm_s": spec.timeouts.takeoff_s},
        },
        spec.agent,
    )
    agent_config_from_dict(table, f"{scenario.path}: agent config")
    return table
