"""Which fault-injection hooks the installed mock and agent offer (the team's contract, landing branch by branch).

The field test asks the programs it runs, in this process: the mock's parameter
table (MOCK_BOOT_SCALE), its fault-file keys (reboot_at_s, sensor_nan, ...) and
the agent's command-line flags, hidden ones included (--go, --fault-clock-offset-s,
--fault-bus-rx-loss). A scenario that needs a missing hook is not run: the matrix
says which hook it awaits instead of reporting a failure of something never tried.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from typing import Any

AGENT_FLAGS = ("--go", "--fault-clock-offset-s", "--fault-bus-rx-loss")


@dataclass(frozen=True)
class Hooks:
    """What the mock and the agent accept."""

    mock_params: frozenset[str] = frozenset()
    mock_fault_keys: frozenset[str] = frozenset()
    agent_flags: frozenset[str] = frozenset()
    notes: tuple[str, ...] = field(default=())

    @property
    def boot_scale(self) -> bool:
        return "MOCK_BOOT_SCALE" in self.mock_params


def probe() -> Hooks:
    """Ask the installed mock_vehicle and shiner_uav.commands.agent what they accept."""
    notes = []
    params: frozenset[str] = frozenset()
    keys: frozenset[str] = frozenset()
    try:
        from mock_vehicle.faults import FaultSpec
        from mock_vehicle.params import ARDUPILOT, PX4

        params = frozenset(ARDUPILOT) & frozenset(PX4)
        keys = frozenset(FaultSpec.__struct_fields__)
    except (ImportError, AttributeError) as exc:  # pragma: no cover - the mock ships with the package
        notes.append(f"mock not introspectable: {exc}")
    flags: frozenset[str] = frozenset()
    try:
        from shiner_uav.commands import agent as agent_cmd

        parser = argparse.ArgumentParser()
        agent_cmd.register(parser.add_subparsers())
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        flags = frozenset(sub.choices["agent"]._option_string_actions)
    except (ImportError, StopIteration, KeyError, AttributeError) as exc:  # pragma: no cover
        notes.append(f"agent not introspectable: {exc}")
    return Hooks(mock_params=params, mock_fault_keys=keys, agent_flags=flags, notes=tuple(notes))


def all_hooks() -> Hooks:
    """Every hook of the contract (for stand-in programs that accept anything)."""
    return Hooks(mock_params=frozenset({"MOCK_BOOT_SCALE"}),
                 mock_fault_keys=frozenset({"reboot_at_s", "sensor_nan"}), agent_flags=frozenset(AGENT_FLAGS))


def missing(spec: Any, hooks: Hooks) -> list[str]:
    """The hooks a FieldScenario needs that `hooks` lacks, as readable names (empty: it can run)."""
    out = []
    for table in _fault_tables(spec.mock.faults):
        for key in table:
            if key not in hooks.mock_fault_keys:
                out.append(f"mock fault `{key}`")
    for sysid in ["all"] + sorted(k for k in spec.faults.agent if k != "all"):
        f = spec.faults.agent.get(sysid)
        if f is None:
            continue
        if f.clock_offset_s and "--fault-clock-offset-s" not in hooks.agent_flags:
            out.append("agent flag --fault-clock-offset-s")
        if f.bus_rx_loss and "--fault-bus-rx-loss" not in hooks.agent_flags:
            out.append("agent flag --fault-bus-rx-loss")
    return sorted(set(out))


def _fault_tables(faults: dict[str, Any]) -> list[dict[str, Any]]:
    tables = []
    if isinstance(faults.get("all"), dict):
        tables.append(faults["all"])
    for table in (faults.get("vehicle") or {}).values():
        if isinstance(table, dict):
            tables.append(table)
    return tables
