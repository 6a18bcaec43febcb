"""What the runner hands out to the ground: the acknowledgement of an operator's command and a
status snapshot (the BUS package's status / ack messages carry these fields)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class OperatorAck:
    """What to acknowledge for an operator's command: accepted, a one-line detail, the phase after it."""

    accepted: bool
    detail: str
    phase: str


def status_snapshot(runner: Any) -> dict[str, Any]:
    """A snapshot of one agent for `swarm status`: phase, position, battery, neighbours, failsafes, clock.

    `failsafe_last`: the failsafe the vehicle is in now (or holds for), else the last one it
    logged, "" for none; `failsafe_age_s`: seconds since the last failsafe was logged."""
    state = runner.vehicle_state()
    now = runner.clock.now()
    own = runner.own_ned(state)
    lc = runner.lifecycle
    hb = state.heartbeat_time_s
    last_kind, last_s = runner.last_failsafe
    active = lc.failsafe_kind or next((k for k in lc.holding_for if k != "operator"), "")
    return {
        "sysid": runner.sysid, "phase": lc.phase.value, "flight_state": lc.flight_state.name,
        "lat_deg": state.lat_deg, "lon_deg": state.lon_deg, "relative_alt_m": state.relative_alt_m,
        "north_m": own[0] if own else None, "east_m": own[1] if own else None,
        "battery_pct": state.battery_remaining_pct, "neighbours": runner.table.count_fresh(now),
        "autopilot_heard_s": None if hb is None else now - hb,
        "failsafe": lc.failsafe_kind, "holding_for": lc.holding_for, "waiting_for": list(lc.waiting_for),
        "clock_offset_s": runner.clock_offset.offset_s, "reference_source": lc.reference_source,
        "steps": lc.steps_done, "autopilot_says": state.statustext,
        "mode": state.mode, "armed": state.armed, "alt_amsl_m": state.alt_amsl_m,
        "battery_v": state.battery_voltage_v, "gps_fix": state.gps_fix_type, "satellites": state.gps_satellites,
        "uptime_s": now - runner.started_s, "frame_id": runner.frame_id,
        "failsafe_last": active or last_kind, "failsafe_age_s": None if last_s is None else now - last_s,
    }
