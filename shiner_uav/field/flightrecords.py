"""Is every flight record complete? The agents' records against their logs and the mock's ground truth.

A record is complete when it has one step line per step (k = 0, 1, ... with no
gap and no repeat), the same steps as the agent's log (what the summary counts),
every step the run asked for (unless the vehicle was expected to stop early),
and when the ground truth has the vehicle all along while it stepped, at the
place the agent said it was (each step's own position against the truth at the
time of the position fix, within a tolerance).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from shiner_uav.field.records import FieldState, Truth


@dataclass
class RecordCheck:
    """One vehicle's record against its log and the ground truth."""

    sysid: int
    record_steps: int = 0
    log_steps: int = 0
    problems: list[str] = field(default_factory=list)
    position_error_m: list[float] = field(default_factory=list)  # per recorded step (NaN: no truth then)
    step_times_unix: list[float] = field(default_factory=list)  # the log's step times
    longest_pause_s: float = 0.0  # the longest time between two consecutive steps

    @property
    def max_position_error_m(self) -> float | None:
        errs = [e for e in self.position_error_m if np.isfinite(e)]
        return max(errs) if errs else None


def read_steps(path: Path) -> tuple[dict[str, Any] | None, list[dict[str, Any]]]:
    """(header, step lines) of a flight record; a torn or garbled line (a killed process) is skipped."""
    header, steps = None, []
    if not path.is_file():
        return None, []
    with path.open(encoding="utf-8", errors="replace") as fh:
        for line in fh:
            try:
                obj = json.loads(line)
            except ValueError:
                continue
            if not isinstance(obj, dict):
                continue
            if obj.get("type") == "header":
                header = obj
            elif obj.get("type") == "step" and isinstance(obj.get("k"), int):
                steps.append(obj)
    return header, steps


def _gaps(ks: list[int]) -> tuple[list[int], list[int]]:
    """(missing k, repeated k) of a step index sequence that should be 0, 1, 2, ..."""
    seen: set[int] = set()
    repeated: set[int] = set()
    for k in ks:
        if k in seen:
            repeated.add(k)
        seen.add(k)
    top = max(ks) if ks else -1
    return [k for k in range(top + 1) if k not in seen], sorted(repeated)


def _short(ks: list[int]) -> str:
    text = ", ".join(map(str, ks[:8]))
    return text + (f" (+{len(ks) - 8} more)" if len(ks) > 8 else "")


def check_record(sysid: int, record_dir: Path, state: FieldState, truth: Truth | None, steps: int,
                 may_stop_early: bool, tolerance_m: float, truth_gap_max_s: float,
                 killed: bool = False) -> RecordCheck:
    """The completeness of vehicle `sysid`'s record (see the module docstring)."""
    out = RecordCheck(sysid)
    track = state.tracks[sysid]
    log = {s.k: s for s in track.steps}
    out.log_steps = len(track.steps)
    out.step_times_unix = [s.t for s in sorted(track.steps, key=lambda s: s.k)]
    header, rec = read_steps(record_dir / f"sysid-{sysid}.jsonl")
    out.record_steps = len(rec)
    if header is None and (rec or track.steps):
        out.problems.append(f"vehicle {sysid}: no flight record header in {record_dir}")
    ks = [int(s["k"]) for s in rec]
    missing, repeated = _gaps(ks)
    if missing:
        out.problems.append(f"vehicle {sysid}: record misses step(s) {_short(missing)}")
    if repeated:
        out.problems.append(f"vehicle {sysid}: record repeats step(s) {_short(repeated)}")
    log_missing, log_repeated = _gaps([s.k for s in track.steps])
    if log_missing or log_repeated:
        out.problems.append(f"vehicle {sysid}: log misses step(s) {_short(log_missing)} "
                            f"or repeats {_short(log_repeated)}")
    only_log = sorted(set(log) - set(ks))
    if killed and only_log == [max(log)]:
        only_log = []  # SIGKILLed between writing its log line and its record line
    only_record = sorted(set(ks) - set(log))
    if only_log or only_record:
        out.problems.append(f"vehicle {sysid}: log and record disagree (log only: {_short(only_log) or '-'}; "
                            f"record only: {_short(only_record) or '-'})")
    if not may_stop_early and len(set(ks) | set(log)) < steps:
        out.problems.append(f"vehicle {sysid}: {len(set(ks) | set(log))} of {steps} steps")
    if len(out.step_times_unix) > 1:
        out.longest_pause_s = float(np.max(np.diff(out.step_times_unix)))
    if truth is not None:
        _against_truth(out, rec, log, truth, tolerance_m, truth_gap_max_s)
    return out


def _against_truth(out: RecordCheck, rec: list[dict[str, Any]], log: dict[int, Any], truth: Truth,
                   tolerance_m: float, truth_gap_max_s: float) -> None:
    times, pts = truth.track(out.sysid)
    if not log:
        return
    first, last = min(s.t for s in log.values()), max(s.t for s in log.values())
    if len(times) == 0 or times[0] > first or times[-1] < last:
        out.problems.append(f"vehicle {out.sysid}: ground truth does not cover its steps")
        return
    inside = times[(times >= first - truth_gap_max_s) & (times <= last + truth_gap_max_s)]
    if len(inside) > 1 and float(np.max(np.diff(inside))) > truth_gap_max_s:
        out.problems.append(f"vehicle {out.sysid}: ground truth gap of {float(np.max(np.diff(inside))):.1f} s "
                            f"while stepping (threshold {truth_gap_max_s:g} s)")
    far = []
    for entry in rec:
        step = log.get(int(entry["k"]))
        own = entry.get("own") or {}
        try:
            north, east = float(own["north_m"]), float(own["east_m"])
            age = max(0.0, float(entry["t_s"]) - float(own["position_time_s"]))
        except (KeyError, TypeError, ValueError):
            out.position_error_m.append(float("nan"))
            continue
        if step is None:
            out.position_error_m.append(float("nan"))
            continue
        at = step.t - age
        true_n = float(np.interp(at, times, pts[:, 0]))
        true_e = float(np.interp(at, times, pts[:, 1]))
        err = float(np.hypot(north - true_n, east - true_e))
        out.position_error_m.append(err)
        if err > tolerance_m:
            far.append(int(entry["k"]))
    if far:
        out.problems.append(f"vehicle {out.sysid}: step(s) {_short(far)} from a position more than "
                            f"{tolerance_m:g} m off the ground truth (max {out.max_position_error_m:.1f} m)")
