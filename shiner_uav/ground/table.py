"""The swarm status table: one row per vehicle from what a ground station heard (pure).

Rows come from each vehicle's latest StatusMessage (1 Hz) and its receive time on the ground
station's monotonic clock; a vehicle expected but never heard gets a row of its own. The
freshness of a row is judged on the receive time alone (a drone's clock can be off), and the
clock columns say how far off: `clock_s` is the companion's clock against the autopilot's GPS
time (from the status), `vs_ground_s` the drone's clock against this station's.

`render` makes a rich Table; `to_json` a JSON-ready dict. Nothing here opens a socket.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Iterable

STALE_S = 3.0
"""A vehicle not heard for longer than this (three status periods) is shown as stale."""
CLOCK_WARN_S = 1.0
"""Clock offsets beyond this are highlighted (the agent copes, the operator should fix the time)."""


@dataclass(frozen=True)
class Row:
    """One vehicle as the table shows it; None: unknown."""

    sysid: int
    heard_s: float | None  # seconds since its last status (None: never heard)
    phase: str = ""
    mode: str = ""
    armed: bool = False
    lat_deg: float | None = None
    lon_deg: float | None = None
    relative_alt_m: float | None = None
    battery_pct: int | None = None
    battery_v: float | None = None
    gps_fix: int = 0
    satellites: int = 0
    neighbours: int = 0
    failsafe: str = ""
    failsafe_age_s: float | None = None
    clock_s: float | None = None
    vs_ground_s: float | None = None
    rejected: int = 0
    expected: bool = True

    @property
    def state(self) -> str:
        """"ok", "stale" (not heard for STALE_S) or "missing" (never heard)."""
        if self.heard_s is None:
            return "missing"
        return "stale" if self.heard_s > STALE_S else "ok"


def rows(statuses: dict, now_s: float, expected: Iterable[int] | None = None,
         vs_ground: dict[int, float] | None = None) -> list[Row]:
    """Rows of every vehicle heard or expected, by sysid. `statuses`: sysid -> (StatusMessage,
    receive monotonic s), as GroundStation.statuses; `vs_ground`: GroundStation.clock_offsets()."""
    want = set(expected or ())
    vs_ground = vs_ground or {}
    out: list[Row] = []
    for sysid in sorted(set(statuses) | want):
        entry = statuses.get(sysid)
        if entry is None:
            out.append(Row(sysid, None))
            continue
        st, rx_s = entry
        out.append(Row(
            sysid, max(0.0, now_s - rx_s), st.phase, st.mode, st.armed, st.lat_deg, st.lon_deg, st.relative_alt_m,
            st.battery_pct, st.battery_v, st.gps_fix, st.satellites, st.neighbours, st.failsafe,
            st.failsafe_age_s, st.clock_offset_s, vs_ground.get(sysid), st.rejected,
            expected=not want or sysid in want))
    return out


def missing(table: list[Row]) -> list[int]:
    """Expected vehicles not heard within STALE_S."""
    return [r.sysid for r in table if r.expected and r.state != "ok"]


def _age(seconds: float | None) -> str:
    if seconds is None:
        return "-"
    if seconds < 60:
        return f"{seconds:.1f} s"
    if seconds < 3600:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def cells(r: Row) -> list[str]:
    """The row's text cells, in COLUMNS order."""
    if r.heard_s is None:
        return [str(r.sysid), "not heard", "", "", "", "", "", "never", "", ""]
    pos = "-" if r.lat_deg is None else f"{r.lat_deg:.6f}, {r.lon_deg:.6f}"
    alt = "-" if r.relative_alt_m is None else f"{r.relative_alt_m:.1f}"
    batt = "-" if r.battery_pct is None else f"{r.battery_pct} %"
    if r.battery_v is not None:
        batt += f" {r.battery_v:.1f} V" if batt != "-" else f"{r.battery_v:.1f} V"
    gps = f"fix {r.gps_fix}, {r.satellites} sats"
    fs = "" if not r.failsafe else (r.failsafe + (f" ({_age(r.failsafe_age_s)} ago)" if r.failsafe_age_s is not None
                                                  else ""))
    clock = "-" if r.clock_s is None else f"{r.clock_s:+.2f} s"
    if r.vs_ground_s is not None and abs(r.vs_ground_s) > CLOCK_WARN_S:
        clock += f" ({r.vs_ground_s:+.1f} vs here)"
    phase = r.phase + (" armed" if r.armed else "") + (f" [{r.mode}]" if r.mode else "")
    return [str(r.sysid), phase, pos, alt, batt, gps, str(r.neighbours), _age(r.heard_s) + " ago", fs, clock]


COLUMNS = ("sysid", "phase", "position (lat, lon)", "alt m", "battery", "GPS", "nbrs", "last heard", "failsafe",
           "clock vs GPS")


def render(table: list[Row], title: str = ""):
    """A rich Table of the rows (stale rows dim, missing ones red, large clock offsets yellow)."""
    from rich.table import Table

    t = Table(title=title or None, title_justify="left", expand=False)
    for name in COLUMNS:
        t.add_column(name, justify="right" if name in ("sysid", "alt m", "nbrs") else "left", no_wrap=True)
    for r in table:
        style = {"missing": "bold red", "stale": "dim"}.get(r.state, "")
        if r.state == "ok" and (r.failsafe and (r.failsafe_age_s or 0.0) < 10.0):
            style = "yellow"
        if r.state == "ok" and r.clock_s is not None and abs(r.clock_s) > CLOCK_WARN_S:
            style = style or "yellow"
        t.add_row(*cells(r), style=style or None)
    return t


def to_json(table: list[Row], swarm: str, t_unix_s: float) -> dict:
    """The table as a JSON-ready dict: every row's fields plus its state, and the missing sysids."""
    return {"swarm": swarm, "t_unix_s": t_unix_s,
            "vehicles": [{**asdict(r), "state": r.state} for r in table], "missing": missing(table)}


def summary(table: list[Row]) -> str:
    """One line: how many vehicles are heard, in which phases, who is missing."""
    heard = [r for r in table if r.state == "ok"]
    phases: dict[str, int] = {}
    for r in heard:
        phases[r.phase] = phases.get(r.phase, 0) + 1
    text = f"{len(heard)} heard" + (": " + ", ".join(f"{n} {p}" for p, n in sorted(phases.items())) if phases else "")
    gone = missing(table)
    if gone:
        text += f"; not heard: {', '.join(map(str, gone))}"
    return text
