"""What the flight monitor decides (shiner_uav.field.monitor) and what it records as a failure: plain values."""

from __future__ import annotations

from dataclasses import dataclass

from shiner_uav.field.operator import SendCommand  # the operator's decisions are decisions too


@dataclass(frozen=True)
class SpawnMocks:
    pass


@dataclass(frozen=True)
class SpawnRouter:
    pass


@dataclass(frozen=True)
class SpawnAgent:
    sysid: int


@dataclass(frozen=True)
class GcsLand:
    sysid: int
    reason: str


@dataclass(frozen=True)
class StopAgents:
    """SIGTERM these agents (they land); SIGKILL after grace_s."""

    sysids: tuple[int, ...]
    reason: str
    grace_s: float


@dataclass(frozen=True)
class StopWorld:
    """Stop the mocks and the router: the flight is over."""

    reason: str


@dataclass(frozen=True)
class KillAll:
    """SIGKILL every child now (a second signal)."""


@dataclass(frozen=True)
class Mark:
    """A moment worth a timing and a resource sample (mocks_ready, swarm_start, swarm_end, ...)."""

    name: str


@dataclass(frozen=True)
class Note:
    text: str


@dataclass(frozen=True)
class ProvisionSigning:
    """Give every vehicle its MAVLink 2 signing key over SETUP_SIGNING (--secure), before any agent starts."""


@dataclass(frozen=True)
class SpawnAttacker:
    """Start the hostile process beside the swarm (the attack scenario)."""


Decision = (SpawnMocks | SpawnRouter | SpawnAgent | GcsLand | StopAgents | StopWorld | KillAll | Mark | Note
            | ProvisionSigning | SpawnAttacker | SendCommand)


@dataclass(frozen=True)
class Failure:
    """Something that failed the run: when (monitor time and unix), which vehicle (0: none), what, why."""

    now_s: float
    unix_s: float
    sysid: int
    what: str
    detail: str
