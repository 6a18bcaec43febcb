"""What the field test learns while it runs: agents' JSON log events, mock autopilot events, ground truth.

`FieldState` folds the agents' `--log-format json` lines and the mock's
`--events` lines into per-vehicle tracks (the live progress reads it, the
summary is computed from it). `Truth` is the mock's `--record` CSV: the
vehicles' true positions, relative to the swarm origin, in metres.
"""

from __future__ import annotations

import csv
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

import numpy as np

AUTOPILOT_TIMEOUT_EVENTS = ("guided_timeout", "offboard_loss")
"""Mock events meaning: the autopilot's own setpoint timeout fired (ArduPilot GUIDED, PX4 OFFBOARD)."""

AUTOPILOT_FAILSAFE_EVENTS = ("fence_breach", "battery_low", "battery_critical", "gcs_heartbeat_lost", "died",
                             "ekf_failsafe", "radio_failsafe", "crash")
"""Mock events reported as failsafes in the summary (beside the setpoint timeouts)."""

START_PHASES = ("starting", "connecting", "waiting_healthy", "taking_control", "arming")
SWARM_PHASES = ("ready", "swarming")
AIR_PHASES = ("takeoff", "ready", "swarming", "ending", "hold", "failsafe")
END_PHASES = ("ending", "landing", "done")


@dataclass
class StepSample:
    """One `step` event of one agent (position before the step's move)."""

    k: int
    t: float
    north_m: float
    east_m: float
    brightness: float
    neighbours: int
    deadline_miss: bool
    compute_s: float


@dataclass
class AgentTrack:
    """Everything one agent said about itself, in order."""

    sysid: int
    phase: str = "starting"
    phase_times: dict[str, float] = field(default_factory=dict)
    steps: list[StepSample] = field(default_factory=list)
    neighbour_ages_s: list[float] = field(default_factory=list)
    failsafes: list[dict[str, Any]] = field(default_factory=list)
    exit_code: int | None = None  # from the agent's own "exit" event
    exit_reason: str = ""
    exit_t: float | None = None  # unix time of the agent's "exit" event
    process_code: int | None = None  # the process's exit status
    bad_lines: int = 0
    operator: list[dict[str, Any]] = field(default_factory=list)  # operator commands it handled: kind, accepted, t
    stats: dict[str, Any] = field(default_factory=dict)  # its last "stats" event (bus, neighbour, link counters)

    @property
    def last_step(self) -> StepSample | None:
        return self.steps[-1] if self.steps else None

    @property
    def deadline_misses(self) -> int:
        return sum(1 for s in self.steps if s.deadline_miss)


@dataclass
class FieldState:
    """All tracks, the mock's events, and the orchestrator's own phase."""

    sysids: list[int]
    steps: int
    phase: str = "starting mocks"
    started_unix: float = field(default_factory=time.time)
    tracks: dict[int, AgentTrack] = field(default_factory=dict)
    mock_events: list[dict[str, Any]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)  # orchestrator actions worth reporting
    armed: dict[int, bool] = field(default_factory=dict)  # per vehicle, from the mock's arm/disarm events
    modes: dict[int, str] = field(default_factory=dict)  # per vehicle, from the mock's mode_change events
    commands: list[dict[str, Any]] = field(default_factory=list)  # the operator's commands and their answers
    acks_heard: list[dict[str, Any]] = field(default_factory=list)  # every ack on the bus (sysid, cmd_id, kind, ...)

    def __post_init__(self) -> None:
        for i in self.sysids:
            self.tracks.setdefault(i, AgentTrack(sysid=i))

    # -- agents ---------------------------------------------------------------------------
    def agent_line(self, sysid: int, line: str, now_unix: float | None = None) -> dict[str, Any] | None:
        """Fold one stdout line of agent `sysid`; the parsed event (None if not JSON).

        now_unix: the time to give an event that carries none (default: the wall clock)."""
        track = self.tracks[sysid]
        try:
            ev = json.loads(line)
        except ValueError:
            track.bad_lines += 1
            return None
        if not isinstance(ev, dict):
            track.bad_lines += 1
            return None
        kind = ev.get("event")
        try:
            t = float(ev.get("t", time.time() if now_unix is None else now_unix))
        except (TypeError, ValueError):
            track.bad_lines += 1
            return None
        if kind == "phase":
            track.phase = str(ev.get("phase", "?"))
            track.phase_times.setdefault(track.phase, t)
        elif kind == "step":
            try:
                track.steps.append(StepSample(
                    k=int(ev["k"]), t=t, north_m=float(ev["north_m"]), east_m=float(ev["east_m"]),
                    brightness=float(ev.get("brightness", float("nan"))),
                    neighbours=int(ev.get("neighbours", 0)),
                    deadline_miss=bool(ev.get("deadline_miss", False)),
                    compute_s=float(ev.get("compute_s", 0.0)),
                ))
            except (KeyError, TypeError, ValueError):
                track.bad_lines += 1
                return ev
            track.neighbour_ages_s.extend(float(a) for a in ev.get("neighbour_age_s", ()) or ())
            if track.phase not in ("swarming",):
                track.phase = "swarming"
                track.phase_times.setdefault("swarming", t)
        elif kind == "failsafe":
            track.failsafes.append({"sysid": sysid, "source": "agent", "kind": str(ev.get("kind", "?")),
                                    "action": str(ev.get("action", "")), "detail": str(ev.get("detail", "")),
                                    "t": t})
        elif kind == "operator":
            track.operator.append({"t": t, "kind": str(ev.get("kind", "?")), "accepted": bool(ev.get("accepted")),
                                   "detail": str(ev.get("detail", "")), "phase": str(ev.get("phase", ""))})
        elif kind == "stats":
            track.stats = {k: v for k, v in ev.items() if k not in ("t", "sysid", "event") and isinstance(v, dict)}
        elif kind == "exit":
            try:
                track.exit_code = int(ev.get("code", -1))
            except (TypeError, ValueError):
                track.exit_code = -1
            track.exit_reason = str(ev.get("reason", ""))
            track.exit_t = t
        return ev

    # -- mock -------------------------------------------------------------------------------
    def mock_line(self, line: str) -> dict[str, Any] | None:
        """Fold one line of a mock's --events file."""
        try:
            ev = json.loads(line)
        except ValueError:
            return None
        if isinstance(ev, dict) and "event" in ev:
            self.mock_events.append(ev)
            try:
                sysid = int(ev.get("sysid", 0))
            except (TypeError, ValueError):
                return ev
            if ev["event"] in ("arm", "disarm"):
                self.armed[sysid] = ev["event"] == "arm"
            elif ev["event"] == "mode_change":
                self.modes[sysid] = str(ev.get("mode", ""))
            return ev
        return None

    def events_of(self, names: Iterable[str]) -> list[dict[str, Any]]:
        wanted = set(names)
        return [e for e in self.mock_events if e.get("event") in wanted]

    def guided_timeouts(self) -> list[dict[str, Any]]:
        return self.events_of(AUTOPILOT_TIMEOUT_EVENTS)

    def last_mode(self, sysid: int) -> str:
        """The vehicle's mode after its last mode_change event ("" before any)."""
        return self.modes.get(sysid, "")

    def armed_sysids(self) -> set[int]:
        """Vehicles whose last arm/disarm event is an arm."""
        return {i for i, a in self.armed.items() if a}

    # -- views --------------------------------------------------------------------------------
    def failsafes(self) -> list[dict[str, Any]]:
        """Agent failsafes and autopilot failsafes, in time order."""
        out = [f for t in self.tracks.values() for f in t.failsafes]
        for e in self.events_of(AUTOPILOT_FAILSAFE_EVENTS):
            item = {"sysid": int(e.get("sysid", 0)), "source": "autopilot", "kind": e["event"],
                    "t": float(e.get("unix_s", e.get("time_s", 0.0)))}
            item.update({k: v for k, v in e.items() if k not in ("sysid", "event", "time_s", "unix_s")})
            out.append(item)
        return sorted(out, key=lambda f: (f.get("source") != "agent", f.get("t", 0.0)))

    def phase_count(self, phases: Iterable[str]) -> int:
        wanted = set(phases)
        return sum(1 for t in self.tracks.values() if t.phase in wanted)

    def current_step(self) -> int:
        """The lowest step a running agent has reported (0 before the first; the last one after all ended)."""
        live = [t.last_step.k for t in self.tracks.values()
                if t.last_step is not None and t.exit_code is None and t.process_code is None]
        if live:
            return min(live)
        done = [t.last_step.k + 1 for t in self.tracks.values() if t.last_step is not None]
        return max(done) if done else 0

    def latest_positions(self) -> np.ndarray:
        """(n, 2) last reported positions of the agents that have stepped."""
        pts = [(t.last_step.north_m, t.last_step.east_m) for t in self.tracks.values() if t.last_step]
        return np.array(pts, dtype=float).reshape(-1, 2)

    def neighbours_now(self) -> list[int]:
        return [t.last_step.neighbours for t in self.tracks.values() if t.last_step]


@dataclass(frozen=True)
class Truth:
    """The mock's ground-truth record: one row per vehicle per record tick."""

    time_s: np.ndarray
    sysid: np.ndarray
    north_m: np.ndarray
    east_m: np.ndarray
    down_m: np.ndarray
    armed: np.ndarray
    mode: np.ndarray
    vn_mps: np.ndarray | None = None  # the mock's true velocity (None: not in the record)
    ve_mps: np.ndarray | None = None

    @property
    def sysids(self) -> list[int]:
        return sorted(int(i) for i in np.unique(self.sysid))

    def track(self, sysid: int) -> tuple[np.ndarray, np.ndarray]:
        """(times, (n, 3) north/east/down) of one vehicle, time-sorted."""
        sel = self.sysid == sysid
        order = np.argsort(self.time_s[sel], kind="stable")
        pts = np.stack([self.north_m[sel], self.east_m[sel], self.down_m[sel]], axis=-1)
        return self.time_s[sel][order], pts[order]

    def positions_at(self, sysids: list[int], times_s: np.ndarray) -> np.ndarray:
        """(len(times), len(sysids), 2) north/east of each vehicle at each time (linear in time; NaN outside)."""
        times_s = np.asarray(times_s, dtype=float)
        out = np.full((len(times_s), len(sysids), 2), np.nan)
        for j, i in enumerate(sysids):
            t, pts = self.track(i)
            if len(t) == 0:
                continue
            for c in range(2):
                out[:, j, c] = np.interp(times_s, t, pts[:, c], left=np.nan, right=np.nan)
        return out

    def speeds(self, sysid: int) -> tuple[np.ndarray, np.ndarray]:
        """(times, true horizontal speed m/s) of one vehicle, time-sorted (empty without velocities)."""
        if self.vn_mps is None or self.ve_mps is None:
            return np.empty(0), np.empty(0)
        sel = self.sysid == sysid
        order = np.argsort(self.time_s[sel], kind="stable")
        return self.time_s[sel][order], np.hypot(self.vn_mps[sel], self.ve_mps[sel])[order]

    def final_state(self, sysid: int) -> tuple[bool, float] | None:
        """(armed, height above the origin in m) in the vehicle's last row, or None if absent."""
        sel = np.flatnonzero(self.sysid == sysid)
        if len(sel) == 0:
            return None
        last = sel[np.argmax(self.time_s[sel])]
        return bool(self.armed[last]), float(-self.down_m[last])


def _truthy(text: str) -> bool:
    return text.strip().lower() in ("1", "true", "yes", "armed")


def mock_clock_offset_s(events_path: Path) -> float | None:
    """unix time minus the mock's time_s, from the first event that carries both (None if none does)."""
    if not Path(events_path).is_file():
        return None
    with open(events_path) as fh:
        for line in fh:
            try:
                ev = json.loads(line)
                return float(ev["unix_s"]) - float(ev["time_s"])
            except (ValueError, KeyError, TypeError):
                continue
    return None


def load_truth(paths: Iterable[Path], offsets_s: Iterable[float | None] | None = None) -> Truth:
    """Read mock --record CSV files (columns per the contract) into one Truth.

    offsets_s: per file, seconds to add to its time_s (each mock process has its own
    clock; with every offset known, Truth.time_s is unix time). None: times as written.
    """
    cols: dict[str, list[Any]] = {k: [] for k in ("time_s", "sysid", "north_m", "east_m", "down_m", "armed", "mode",
                                                   "vn_mps", "ve_mps")}
    paths = list(paths)
    offsets = list(offsets_s) if offsets_s is not None else [None] * len(paths)
    for path, offset in zip(paths, offsets):
        if not Path(path).is_file():
            continue
        shift = offset or 0.0
        with open(path, newline="") as fh:
            for row in csv.DictReader(fh):
                try:
                    row_values = (float(row["time_s"]) + shift, int(row["sysid"]), float(row["north_m"]),
                                  float(row["east_m"]), float(row["down_m"]), _truthy(row.get("armed", "0")),
                                  row.get("mode", ""), float(row.get("vn_mps") or "nan"),
                                  float(row.get("ve_mps") or "nan"))
                except (KeyError, TypeError, ValueError):
                    continue  # a torn last line of a killed process
                for name, value in zip(cols, row_values):
                    cols[name].append(value)
    return Truth(
        time_s=np.array(cols["time_s"], dtype=float), sysid=np.array(cols["sysid"], dtype=int),
        north_m=np.array(cols["north_m"], dtype=float), east_m=np.array(cols["east_m"], dtype=float),
        down_m=np.array(cols["down_m"], dtype=float), armed=np.array(cols["armed"], dtype=bool),
        mode=np.array(cols["mode"], dtype=object), vn_mps=np.array(cols["vn_mps"], dtype=float),
        ve_mps=np.array(cols["ve_mps"], dtype=float),
    )


def step_positions(state: FieldState, steps: int) -> np.ndarray:
    """(steps, N, 2) positions the agents reported at the start of steps 0..steps-1 (NaN if missing)."""
    out = np.full((steps, len(state.sysids), 2), np.nan)
    for j, i in enumerate(state.sysids):
        for s in state.tracks[i].steps:
            if 0 <= s.k < steps:
                out[s.k, j] = (s.north_m, s.east_m)
    return out


def step_times_unix(state: FieldState, steps: int, dt_s: float) -> np.ndarray:
    """(steps + 1,) unix time of the start of each step (median over agents), and the end of the last."""
    times = np.full(steps + 1, np.nan)
    per_k: dict[int, list[float]] = {}
    for t in state.tracks.values():
        for s in t.steps:
            per_k.setdefault(s.k, []).append(s.t)
    for k, ts in per_k.items():
        if 0 <= k < steps:
            times[k] = float(np.median(ts))
    known = np.flatnonzero(np.isfinite(times[:steps]))
    if len(known) == 0:
        return times
    # fill gaps (and the end of the last step) on the nominal grid from the nearest known step
    for k in range(steps + 1):
        if not np.isfinite(times[k]):
            near = known[np.argmin(np.abs(known - k))]
            times[k] = times[near] + (k - near) * dt_s
    return times
