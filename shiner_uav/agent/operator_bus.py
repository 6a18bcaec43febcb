"""The agent's side of the operator's bus: swarm commands in, acknowledgements and a 1 Hz status out.

Every command a `DroneEndpoint` hands over (addressed to this sysid, new, not superseded by a
later one; with security on, verified against the operator key before it got here) goes to
`AgentRunner.operator_command` and its answer is acknowledged at once (accepted, detail, the
phase after it). Decided:

- With `require_authenticated` (the agent was started with a keyring) the bus must be a signed
  one, and a command that reached us unauthenticated anyway is refused without an answer: an
  acknowledgement would tell a forger what the swarm does. Never acknowledged, counted.
- A command for another sysid gets no answer (the endpoint already drops those).
- A go carrying a reference point that is not a usable point is refused with an answer.
- The status goes out every `status_period_s` on the runner's own clock, and at once after each
  command, so `swarm status` sees the new phase without waiting for the next second.

`status_message` (pure) turns `AgentRunner.status()` plus the bus counters into the wire's
StatusMessage: every value out of its wire range becomes "unknown" rather than a status every
receiver would refuse.
"""

from __future__ import annotations

import math
from typing import Any

from shiner_uav.bus.endpoints import DroneEndpoint
from shiner_uav.bus.messages import (
    ALT_AMSL_RANGE,
    BATTERY_V_RANGE,
    FAILSAFE_PATTERN,
    MAX_MODE_LEN,
    REL_ALT_RANGE,
    StatusMessage,
    SwarmCommand,
    make_status,
)
from shiner_uav.bus.wire import FlightState
from shiner_uav.core.geodesy import GeoPoint

STATUS_PERIOD_S = 1.0


def _in(value: Any, bounds: tuple[float, float]) -> float | None:
    if value is None or isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    value = float(value)
    return value if math.isfinite(value) and bounds[0] <= value <= bounds[1] else None


def _count(value: Any, high: int) -> int:
    if value is None or not isinstance(value, (int, float)) or not math.isfinite(value):
        return 0
    return int(min(max(round(value), 0), high))


def _failsafe_text(kind: str) -> str:
    text = str(kind or "").lower()
    return text if FAILSAFE_PATTERN.fullmatch(text) else "other"


def status_message(snap: dict[str, Any], seq: int, sent_time_s: float, *, rejected: int = 0,
                   last_cmd_id: int = 0) -> StatusMessage:
    """The StatusMessage of one `AgentRunner.status()` snapshot (see the module docstring)."""
    lat, lon = _in(snap.get("lat_deg"), (-90.0, 90.0)), _in(snap.get("lon_deg"), (-180.0, 180.0))
    if lat is None or lon is None or (abs(lat) < 1e-7 and abs(lon) < 1e-7):
        lat = lon = None  # lat = lon = 0: the autopilot has no position yet
    pct = _in(snap.get("battery_pct"), (0.0, 100.0))
    mode = "".join(ch if " " <= ch <= "~" else "?" for ch in str(snap.get("mode", "")))[:MAX_MODE_LEN]
    offset = snap.get("clock_offset_s")  # autopilot GPS time minus the companion's clock
    return make_status(
        snap["sysid"], seq, sent_time_s, snap["phase"], FlightState[snap["flight_state"]],
        mode=mode, armed=bool(snap.get("armed")), lat_deg=lat, lon_deg=lon,
        alt_amsl_m=_in(snap.get("alt_amsl_m"), ALT_AMSL_RANGE),
        relative_alt_m=_in(snap.get("relative_alt_m"), REL_ALT_RANGE),
        battery_pct=None if pct is None else int(round(pct)),
        battery_v=_in(snap.get("battery_v"), BATTERY_V_RANGE),
        gps_fix=_count(snap.get("gps_fix"), 8), satellites=_count(snap.get("satellites"), 255),
        neighbours=_count(snap.get("neighbours"), 255), failsafe=_failsafe_text(snap.get("failsafe_last", "")),
        failsafe_age_s=_in(snap.get("failsafe_age_s"), (0.0, 1e9)),
        clock_offset_s=None if _in(offset, (-1e9, 1e9)) is None else -float(offset),  # type: ignore[arg-type]
        last_cmd_id=int(last_cmd_id), uptime_s=_in(snap.get("uptime_s"), (0.0, 1e9)) or 0.0,
        rejected=max(0, int(rejected)), frame_id=int(snap.get("frame_id") or 0))


class OperatorBus:
    """Commands, acks and status of one running agent (see the module docstring).

    `runner`: the AgentRunner (its bus, sysid, clock, swarm time, operator_command, status).
    `counters`: commands, acks, refused_unauthenticated, bad_reference, status_published,
    status_errors; the endpoint's own counters are in `endpoint.counters`.
    """

    def __init__(self, runner: Any, swarm: str, *, require_authenticated: bool = False,
                 status_period_s: float = STATUS_PERIOD_S) -> None:
        self.runner = runner
        self.endpoint = DroneEndpoint(runner.bus, swarm, runner.sysid, unix_s=runner.swarm_unix)
        self.require_authenticated = require_authenticated
        if require_authenticated and not self.endpoint.authenticated:
            raise ValueError("commands must be authenticated but the bus is not a signed one (open it with a keyring)")
        self.status_period_s = float(status_period_s)
        self.next_status_s = runner.clock.now()
        self.counters: dict[str, int] = {"commands": 0, "acks": 0, "refused_unauthenticated": 0, "bad_reference": 0,
                                         "status_published": 0, "status_errors": 0}
        self._seq = 0
        self.endpoint.on_command(self._on_command)

    # ------------------------------------------------------------------ commands
    def _on_command(self, cmd: SwarmCommand) -> None:
        self.counters["commands"] += 1
        if self.require_authenticated and not self.endpoint.authenticated:
            self.counters["refused_unauthenticated"] += 1
            self.runner._log({"event": "info", "message": f"unauthenticated {cmd.kind} refused (not answered)"})
            return
        reference = None
        if cmd.reference is not None:
            try:
                reference = GeoPoint(lat_deg=cmd.reference[0], lon_deg=cmd.reference[1], alt_m=cmd.reference[2])
            except ValueError as exc:
                self.counters["bad_reference"] += 1
                self._acknowledge(cmd, False, f"refused: bad reference point ({exc})", self.runner.lifecycle.phase.value)
                return
        ack = self.runner.operator_command(cmd.kind, reference=reference, targets=cmd.targets)
        if ack is None:
            return
        self._acknowledge(cmd, ack.accepted, ack.detail, ack.phase)
        self.next_status_s = self.runner.clock.now()  # the new phase goes out with the next tick

    def _acknowledge(self, cmd: SwarmCommand, accepted: bool, detail: str, phase: str) -> None:
        self.endpoint.acknowledge(cmd, accepted, detail, phase)
        self.counters["acks"] += 1

    # ------------------------------------------------------------------ status
    def rejected(self) -> int:
        """Payloads this drone refused: signature/replay (secure bus), range/sequence (the
        neighbour table), malformed commands (the endpoint)."""
        bus = dict(getattr(self.runner.bus, "counters", {}))
        table = self.runner.table.counters
        cmd = sum(v for k, v in self.endpoint.counters.items() if k.startswith("cmd_"))
        return int(bus.get("rejected", 0)) + sum(v for k, v in table.items() if k != "accepted") + cmd

    def tick(self, now_s: float) -> None:
        """Publish the status if it is due."""
        if now_s < self.next_status_s - 1e-9:
            return
        self.publish_status()
        nxt = self.next_status_s + self.status_period_s
        self.next_status_s = nxt if nxt > now_s else now_s + self.status_period_s

    def publish_status(self) -> StatusMessage | None:
        """Put this drone's status now; None (counted) if it cannot be built or sent."""
        from shiner_uav.bus.base import BusError

        try:
            msg = status_message(self.runner.status(), self._seq, self.runner.swarm_unix(),
                                 rejected=self.rejected(), last_cmd_id=self.endpoint.last_cmd_id)
            self.endpoint.publish_status(msg)
        except (ValueError, BusError):
            self.counters["status_errors"] += 1
            return None
        self._seq += 1
        self.counters["status_published"] += 1
        return msg
