"""Field-test scenarios (configs/field/*.toml): who flies where, over which field, with which rule.

A scenario is everything `shiner-uav field` needs to lay out a run: the swarm
reference point, where the vehicles spawn, the brightness field the mock
vehicles' sensors read, the rule and its step period, the agents' config
overrides, the mock's parameters and injected faults, and what to measure.
Positions are (north_m, east_m) in the swarm frame around `origin`.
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
from shiner_uav.core.fields import field_from_config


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
    """How the mock vehicles run: processes, autopilot parameters, sensor and record rates, faults.

    faults: a table written verbatim as the mock's --faults TOML file (mock_vehicle's format).
    """

    processes: int = 1
    params: dict[str, float] = {}
    sensor_rate_hz: float = 5.0
    record_rate_hz: float = 10.0
    faults: dict[str, Any] = {}

    def __post_init__(self) -> None:
        require_positive(self, "sensor_rate_hz", "record_rate_hz")
        if self.processes < 1:
            raise ValueError(f"`processes` must be >= 1, got {self.processes}")


class ExpectedFault(_Struct, kw_only=True):
    """A vehicle whose failsafes (of `kinds`; empty: any) and guided timeouts are expected."""

    sysid: int
    kinds: list[str] = []
    guided_timeouts: bool = True


class FaultPlan(_Struct, kw_only=True):
    """Faults the orchestrator injects itself, and the consequences that are expected.

    kill_sysid / kill_at_step: SIGKILL that vehicle's agent once it reports that step; the
    orchestrator then lands the vehicle over a GCS link, as an operator would.
    expected: vehicles hit by a fault (their failsafes, guided timeouts, early exit are expected).
    expected_everywhere: failsafe kinds expected of any vehicle (a fault applied to every link,
    such as packet loss, can make any agent lose its autopilot's heartbeat for a moment).
    """

    kill_sysid: int = 0
    kill_at_step: int = 0
    expected: list[ExpectedFault] = []
    expected_everywhere: list[str] = []

    def __post_init__(self) -> None:
        if self.kill_sysid < 0 or self.kill_at_step < 0:
            raise ValueError("`kill_sysid` and `kill_at_step` must be >= 0")

    def exempt(self, sysid: int) -> bool:
        """Whether `sysid` is hit by a fault: its agent may exit early or fail."""
        return sysid == self.kill_sysid or any(e.sysid == sysid for e in self.expected)

    def failsafe_expected(self, sysid: int, kind: str) -> bool:
        """Whether a failsafe of `kind` on `sysid` is an expected consequence of the faults."""
        if kind in self.expected_everywhere or (self.kill_sysid and sysid == self.kill_sysid):
            return True
        return any(e.sysid == sysid and (not e.kinds or kind in e.kinds) for e in self.expected)

    def guided_timeouts_expected(self, sysid: int) -> bool:
        """Whether the autopilot's setpoint timeout firing on `sysid` is an expected consequence."""
        if self.kill_sysid and sysid == self.kill_sysid:
            return True
        return any(e.sysid == sysid and e.guided_timeouts for e in self.expected)


class FieldTimeouts(_Struct, kw_only=True):
    """Orchestrator timeouts (s): mock readiness, all airborne, landing after the last step, SIGTERM grace.

    start_concurrency: at most this many agents at once between process start and arming
    (starting a hundred Python processes at once on two cores starves the ones talking to
    their autopilot: command ACKs arrive late, retries collide).
    """

    ready_s: float = 20.0
    takeoff_s: float = 120.0
    landing_s: float = 180.0
    grace_s: float = 5.0
    start_concurrency: int = 6

    def __post_init__(self) -> None:
        require_positive(self, "ready_s", "takeoff_s", "landing_s", "grace_s")
        if self.start_concurrency < 1:
            raise ValueError(f"`start_concurrency` must be >= 1, got {self.start_concurrency}")


class FieldScenario(_Struct, kw_only=True):
    """One field-test scenario as written in configs/field/NAME.toml."""

    description: str = ""
    scale: str = ""
    origin: ReferenceConfig
    vehicles: int
    steps: int
    seed: int = 1
    autopilot: Literal["ardupilot", "px4"] = "ardupilot"
    backend: Literal["pymavlink", "mavsdk"] = "pymavlink"
    layout: Layout = Layout()
    field: dict[str, Any]
    rule: RuleConfig
    fence: FenceConfig = FenceConfig()
    agent: dict[str, Any] = {}
    mock: MockSettings = MockSettings()
    faults: FaultPlan = FaultPlan()
    radii_m: list[float] = []
    envelope_seeds: int = 10
    timeouts: FieldTimeouts = FieldTimeouts()

    def __post_init__(self) -> None:
        for name in ("vehicles", "steps", "envelope_seeds"):
            if getattr(self, name) < 1:
                raise ValueError(f"`{name}` must be >= 1, got {getattr(self, name)}")
        if not all(math.isfinite(r) and r > 0 for r in self.radii_m):
            raise ValueError(f"`radii_m` must be positive, got {self.radii_m}")
        for name in ("dt_s", "rule", "reference", "fence"):
            if name in self.agent:
                raise ValueError(f"`agent.{name}` is set by the scenario itself (use `rule`, `origin`, `fence`)")


class Scenario(msgspec.Struct, frozen=True, kw_only=True):
    """A loaded scenario: name, file, settings and the parsed field."""

    name: str
    path: Path
    spec: FieldScenario
    field: Any


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load configs/field/NAME.toml or a path; ConfigError naming the bad key."""
    table, path = load_toml(name_or_path, "field")
    spec = decode(table, FieldScenario, str(path))
    field = field_from_config(spec.field, where=f"{path}: [field]", base_dir=path.parent)
    scenario = Scenario(name=path.stem, path=path, spec=spec, field=field)
    agent_config_table(scenario, spec.vehicles)  # the agent config it makes must validate too
    return scenario


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def agent_config_table(scenario: Scenario, vehicles: int) -> dict[str, Any]:
    """The agent TOML table for this scenario, validated as an AgentConfig."""
    spec = scenario.spec
    table = _merge(
        {
            "reference": msgspec.to_builtins(spec.origin),
            "rule": msgspec.to_builtins(spec.rule),
            "fence": msgspec.to_builtins(spec.fence),
            "timeouts": {"wait_swarm_s": spec.timeouts.takeoff_s},
        },
        spec.agent,
    )
    agent_config_from_dict(table, f"{scenario.path}: agent config")
    return table


def dump_toml(table: dict[str, Any]) -> str:
    """Serialise a nested table of scalars, lists and tables to TOML text."""
    lines: list[str] = []

    def value(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            if isinstance(v, float) and not math.isfinite(v):
                raise ValueError(f"cannot write non-finite {v} to TOML")
            return repr(v)
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{" + ", ".join(f"{_key(k)} = {value(x)}" for k, x in v.items()) + "}"
        raise TypeError(f"cannot write {type(v).__name__} to TOML")

    def table_body(t: dict[str, Any], prefix: str) -> None:
        scalars = {k: v for k, v in t.items() if not isinstance(v, dict) and not _is_table_array(v)}
        for k, v in scalars.items():
            lines.append(f"{_key(k)} = {value(v)}")
        for k, v in t.items():
            name = f"{prefix}{_key(k)}"
            if isinstance(v, dict):
                lines.append(f"\n[{name}]")
                table_body(v, name + ".")
            elif _is_table_array(v):
                for item in v:
                    lines.append(f"\n[[{name}]]")
                    table_body(item, name + ".")

    table_body(table, "")
    return "\n".join(lines).lstrip("\n") + "\n"


def _is_table_array(v: Any) -> bool:
    return isinstance(v, (list, tuple)) and bool(v) and all(isinstance(x, dict) for x in v)


def _key(k: str) -> str:
    return k if k.replace("_", "").replace("-", "").isalnum() else '"' + k + '"'
