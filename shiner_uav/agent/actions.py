"""What goes in and out of the agent's lifecycle: phases, exit statuses, inputs and actions.

The lifecycle (lifecycle.py) is sans-IO: a `Tick` (time, vehicle state, swarm readiness),
command results, signals and operator commands go in; `Command`, `Step`, `Log` and `Exit`
actions come out for the runner to execute.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Any, Callable

from shiner_uav.bus.wire import FlightState
from shiner_uav.link.base import VehicleState


class Phase(str, Enum):
    CONNECTING = "connecting"
    WAITING_HEALTHY = "waiting_healthy"
    WAITING_GO = "waiting_go"
    TAKING_CONTROL = "taking_control"
    ARMING = "arming"
    TAKEOFF = "takeoff"
    READY = "ready"
    SWARMING = "swarming"
    ENDING = "ending"
    LANDING = "landing"
    DONE = "done"
    HOLD = "hold"
    FAILSAFE = "failsafe"


# Exit statuses of the agent process (documented in `shiner-uav agent --help`).
EXIT_OK = 0  # the end action completed (landed and disarmed), or stopped on the ground
EXIT_ERROR = 1  # could not connect / get healthy / take control / arm / land
EXIT_USAGE = 2  # bad flag or config (raised by the command line, never by the lifecycle)
EXIT_PILOT = 3  # a pilot (someone else) took over
EXIT_FAILSAFE = 4  # a failsafe ended the flight (stale data, battery, take-off, the autopilot's own)
EXIT_HEARTBEAT = 5  # the autopilot stayed silent, or came back rebooted
EXIT_LIMIT = 6  # refused to fly: a hard limit (distance from the reference, ceiling, fence)
EXIT_SIGNAL_TWICE = 130

GROUND_PHASES = frozenset({Phase.CONNECTING, Phase.WAITING_HEALTHY, Phase.WAITING_GO})
"""On the ground and not (yet) taking off."""
STARTING_PHASES = frozenset({Phase.TAKING_CONTROL, Phase.ARMING})
"""On the ground, taking control and arming after a go."""
AIR_PHASES = frozenset({Phase.TAKEOFF, Phase.READY, Phase.SWARMING, Phase.HOLD})
ENDING_PHASES = frozenset({Phase.ENDING, Phase.LANDING})

FLIGHT_STATE = {
    Phase.CONNECTING: FlightState.GROUND, Phase.WAITING_HEALTHY: FlightState.GROUND,
    Phase.WAITING_GO: FlightState.GROUND, Phase.TAKING_CONTROL: FlightState.GROUND,
    Phase.ARMING: FlightState.GROUND, Phase.TAKEOFF: FlightState.TAKEOFF, Phase.READY: FlightState.READY,
    Phase.SWARMING: FlightState.SWARMING, Phase.ENDING: FlightState.LANDING,
    Phase.LANDING: FlightState.LANDING, Phase.DONE: FlightState.LANDED,
    Phase.HOLD: FlightState.HOLD, Phase.FAILSAFE: FlightState.FAILSAFE,
}


@dataclass(frozen=True)
class Command:
    """Run `name` on the link: connect, request_streams, reconnect, take_control, arm, takeoff,
    set_mode, disarm."""

    id: int
    name: str
    arg: object = None


@dataclass(frozen=True)
class Step:
    """Compute and send rule step `k` (0-based) now; `scheduled_s` is when it was due (monotonic)."""

    k: int
    scheduled_s: float


@dataclass(frozen=True)
class Log:
    """A log event: {"event": "phase"|"failsafe"|"info"|"waiting"|"operator", ...}."""

    fields: dict


Emit = Callable[[dict[str, Any]], None]  # where the runner's events go (Log fields, steps, stats)


@dataclass(frozen=True)
class Exit:
    code: int
    reason: str


Action = Command | Step | Log | Exit


@dataclass(frozen=True)
class Tick:
    """What the runner knows now: monotonic time, swarm unix time (the companion's clock,
    corrected to the autopilot's GPS time when known), the vehicle, the swarm."""

    now_s: float
    unix_s: float
    vehicle: VehicleState
    ready_count: int = 1  # vehicles (self included) ready or swarming, fresh on the bus
    ready_since_s: float | None = None  # when the wait_swarm-th of them published its first READY


OPERATOR_KINDS = ("go", "hold", "resume", "land", "rtl")
"""Operator commands the lifecycle answers (Lifecycle.operator)."""
