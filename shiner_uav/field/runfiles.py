"""A field run's files and command lines: what goes into --out, and the argv of every process.

Layout of --out: agent.toml (the agents' config), field.toml, mock/layout-J.toml,
mock/faults.toml, mock/truth-J.csv and events-J.jsonl (written by the mocks),
agents/<sysid>/ (log, stderr, flight record, tlog), zenoh-router.json5 and
zenoh-client.json5 in router mode, keys/ with --secure (shiner_uav.field.security),
attack.json and attacker.log in the attack scenario. Ports: vehicle i is on P+i-1
for its agent and P+N+i-1 for its ground-station link.
"""

from __future__ import annotations

import json
import random
import socket
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from shiner_uav.field.hooks import Hooks
from shiner_uav.field.scenario import Scenario, agent_config_table

MOCK_BOOT = "import sys; from mock_vehicle.cli import main; sys.exit(main())"
AGENT_BOOT = "import sys; from shiner_uav.cli import main; sys.exit(main())"
ROUTER_BOOT = (
    "import sys, threading, zenoh; s = zenoh.open(zenoh.Config.from_file(sys.argv[1])); "
    "print('zenoh router: ready', flush=True); threading.Event().wait()"
)


def toml_text(table: dict[str, Any]) -> str:
    """TOML text of a table of plain values (numpy scalars and tuples allowed)."""
    return tomli_w.dumps(_plain(table))


def _plain(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def free_port_block(count: int, low: int = 20000, high: int = 60000) -> int:
    """A base port P with P .. P+count-1 free for UDP on 127.0.0.1 (checked by binding)."""
    rng = random.Random()
    for _ in range(200):
        base = rng.randrange(low, high - count)
        socks = []
        try:
            for p in range(base, base + count):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", p))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free block of UDP ports found")


def free_tcp_port() -> int:
    """A free TCP port on 127.0.0.1 (the kernel's pick)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def chunks(n: int, k: int) -> list[range]:
    """Split sysids 1..n into k contiguous, nearly equal ranges."""
    k = max(1, min(k, n))
    bounds = np.linspace(0, n, k + 1).round().astype(int)
    return [range(int(a) + 1, int(b) + 1) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]


@dataclass
class RunFiles:
    """Paths, ports and command lines of one run (see the module docstring)."""

    scenario: Scenario
    out: Path
    vehicles: int
    steps: int
    seed: int
    autopilot: str
    backend: str
    swarm: str
    base_port: int
    zenoh: str = "peer"
    router_port: int = 0
    mock_processes: int = 1
    hooks: Hooks = Hooks()
    python: str = sys.executable
    mock_cmd: list[str] | None = None
    agent_cmd: list[str] | None = None
    security: Any = None  # shiner_uav.field.security.RunSecurity with --secure

    @property
    def gcs_base_port(self) -> int:
        return self.base_port + self.vehicles

    @property
    def sysids(self) -> list[int]:
        return list(range(1, self.vehicles + 1))

    def mock_ranges(self) -> list[range]:
        return chunks(self.vehicles, self.mock_processes)

    def agent_dir(self, sysid: int) -> Path:
        return self.out / "agents" / str(sysid)

    def truth_paths(self) -> list[Path]:
        return [self.out / "mock" / f"truth-{j}.csv" for j in range(len(self.mock_ranges()))]

    def events_paths(self) -> list[Path]:
        return [self.out / "mock" / f"events-{j}.jsonl" for j in range(len(self.mock_ranges()))]

    def gcs_connect(self, sysid: int) -> str:
        """The ground station's MAVLink connection to vehicle `sysid`."""
        return f"udpout:127.0.0.1:{self.gcs_base_port + sysid - 1}"

    def router_endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.router_port}"

    # -- files -------------------------------------------------------------------------------------
    def write_inputs(self, spawn_ne_m: np.ndarray) -> None:
        """Everything the processes read: agent config, field, per-mock layouts, mock faults, Zenoh configs."""
        spec = self.scenario.spec
        for sub in ("agents", "mock"):
            (self.out / sub).mkdir(parents=True, exist_ok=True)
        (self.out / "agent.toml").write_text(toml_text(agent_config_table(self.scenario, self.vehicles)))
        (self.out / "field.toml").write_text(toml_text({"field": spec.field}))
        if spec.mock.faults:
            (self.out / "mock" / "faults.toml").write_text(toml_text(spec.mock.faults))
        for j, ids in enumerate(self.mock_ranges()):
            rows = [[float(n), float(e)] for n, e in spawn_ne_m[ids[0] - 1: ids[-1]]]
            (self.out / "mock" / f"layout-{j}.toml").write_text(toml_text({"spawn_ne_m": rows}))
        for sysid in self.sysids:
            self.agent_dir(sysid).mkdir(exist_ok=True)
        if self.zenoh == "router":
            endpoint = self.router_endpoint()
            (self.out / "zenoh-router.json5").write_text(json.dumps(
                {"mode": "router", "listen": {"endpoints": [endpoint]},
                 "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}}, indent=2))
            # a client keeps trying its router (a router restart is part of the fault matrix)
            (self.out / "zenoh-client.json5").write_text(json.dumps(
                {"mode": "client", "connect": {"endpoints": [endpoint], "exit_on_failure": False,
                                               "retry": {"period_init_ms": 250, "period_max_ms": 1000,
                                                         "period_increase_factor": 2}},
                 "scouting": {"multicast": {"enabled": False}}}, indent=2))

    # -- command lines -------------------------------------------------------------------------------
    def mock_params(self) -> dict[str, float]:
        """The mock's --param values: the scenario's, plus MOCK_BOOT_SCALE unless it is 1 or unknown to the mock."""
        mock = self.scenario.spec.mock
        params = dict(mock.params)
        if mock.boot_scale != 1.0 and self.hooks.boot_scale:
            params["MOCK_BOOT_SCALE"] = mock.boot_scale
        return params

    def mock_argv(self, j: int) -> list[str]:
        ids = self.mock_ranges()[j]
        spec = self.scenario.spec
        o = spec.origin
        argv = (self.mock_cmd or [self.python, "-c", MOCK_BOOT]) + [
            "--sysid", str(ids[0]), "--count", str(len(ids)),
            "--mavlink", f"udpin:127.0.0.1:{self.base_port + ids[0] - 1}",
            "--mavlink", f"udpin:127.0.0.1:{self.gcs_base_port + ids[0] - 1}",
            "--autopilot", self.autopilot,
            "--origin", f"{o.lat_deg},{o.lon_deg},{o.alt_m}",
            "--layout", str(self.out / "mock" / f"layout-{j}.toml"),
            "--field", str(self.out / "field.toml"),
            "--sensor-rate-hz", str(spec.mock.sensor_rate_hz),
            "--record", str(self.truth_paths()[j]),
            "--record-rate-hz", str(spec.mock.record_rate_hz),
            "--events", str(self.events_paths()[j]),
            "--seed", str(self.seed + 1000 * j),
        ]
        for name, value in self.mock_params().items():
            argv += ["--param", f"{name}={value:g}"]
        if spec.mock.faults:
            argv += ["--faults", str(self.out / "mock" / "faults.toml")]
        return argv

    def agent_argv(self, sysid: int) -> list[str]:
        argv = (self.agent_cmd or [self.python, "-c", AGENT_BOOT, "agent"]) + [
            "--sysid", str(sysid),
            "--connect", f"udpout:127.0.0.1:{self.base_port + sysid - 1}",
            "--config", str(self.out / "agent.toml"),
            "--swarm", self.swarm,
            "--seed", str(self.seed),
            "--record", str(self.agent_dir(sysid)),
            "--log-format", "json",
            "--backend", self.backend,
            "--wait-swarm", str(self.vehicles),
        ]
        op = self.scenario.spec.operator
        if self.operated:
            # the operator's path (issue 9): wait healthy on the ground for the go, land on the
            # land; the run length is only a backstop (shiner_uav.field.operator)
            argv += ["--go", "operator", "--duration", f"{op.backstop_s(self.steps, self.scenario.spec.rule.dt_s):g}"]
        else:
            argv += ["--steps", str(self.steps)]
            if "--go" in self.hooks.agent_flags:
                argv += ["--go", "now"]  # a run without an operator (unsigned unless --secure)
        if self.security is not None:
            argv += self.security.agent_flags(sysid)
        elif self.operated:
            argv += ["--insecure"]
        if self.zenoh == "router":
            argv += ["--zenoh-config", str(self.out / "zenoh-client.json5")]
        faults = self.scenario.spec.faults.agent_faults(sysid)
        if faults.clock_offset_s:
            argv += ["--fault-clock-offset-s", f"{faults.clock_offset_s:g}"]
        if faults.bus_rx_loss:
            argv += ["--fault-bus-rx-loss", f"{faults.bus_rx_loss:g}"]
        return argv

    @property
    def operated(self) -> bool:
        """Whether the orchestrator is the operator (go, commands, land) of this run."""
        return self.scenario.spec.operator.operated and "--go" in self.hooks.agent_flags

    def station_zenoh_config(self) -> str | None:
        """The ground station's Zenoh config: the router's client, the TLS profile, else the default peer."""
        if self.security is not None and self.security.tls:
            return self.security.ground_zenoh_config()
        return str(self.out / "zenoh-client.json5") if self.zenoh == "router" else None

    def router_argv(self) -> list[str]:
        return [self.python, "-c", ROUTER_BOOT, str(self.out / "zenoh-router.json5")]
