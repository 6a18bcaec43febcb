"""The verdict's checks of the operator's commands (shiner_uav.field.operator): answered, and obeyed.

commands  every command (go, the planned ones, land) was accepted by every vehicle that was running
          through its wait: a refusal (with the vehicle's reason) or silence fails it; a vehicle whose
          agent ended during the wait is named, not failed
held      after each hold, every vehicle that accepted it stopped: its true horizontal speed (the
          mock's ground truth, not what the agent says) below hold_stop_speed_mps from
          hold_stop_within_s after the hold was sent until the next command (the resume); the value is
          the slowest vehicle's stop time
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from shiner_uav.field.output import ids_text
from shiner_uav.field.records import FieldState, Truth


def _check(ok: bool, value: Any, threshold: Any, detail: str) -> dict[str, Any]:
    return {"ok": bool(ok), "value": value, "threshold": threshold, "detail": detail}


def commands_check(state: FieldState, operated: bool) -> dict[str, Any]:
    """The `commands` check (see the module docstring)."""
    if not operated:
        return _check(True, 0, 0, "no operator: the agents took off and ended on their own (--go now, --steps)")
    records = state.commands
    if not any(r["kind"] == "go" for r in records):
        return _check(False, None, "a go", "no go was sent (the agents never all waited for it)")
    problems = []
    for r in records:
        acks = r.get("acks", {})
        for s in r.get("refused", []):
            problems.append(f"{r['kind']} REFUSED by {s}: {acks[str(s)]['detail']}")
        if r.get("silent_running"):
            problems.append(f"{r['kind']}: no answer from sysid {ids_text(r['silent_running'])} "
                            f"after {r.get('sends', 0)} sends")
    kinds = ", ".join(r["kind"] for r in records)
    landed = any(r["kind"] == "land" for r in records)
    detail = "; ".join(problems[:4]) + (f" (+{len(problems) - 4} more)" if len(problems) > 4 else "") if problems \
        else f"{len(records)} commands ({kinds}), each accepted by every running vehicle"
    if not problems and not landed:
        detail += "; no land was needed (every agent ended on its own)"
    return _check(not problems, len(problems), 0, detail)


def held_check(state: FieldState, truth: Truth | None, within_s: float, speed_mps: float) -> dict[str, Any] | None:
    """The `held` check, or None when no hold was sent (see the module docstring)."""
    holds = [i for i, r in enumerate(state.commands) if r["kind"] == "hold"]
    if not holds:
        return None
    if truth is None or truth.vn_mps is None or not np.isfinite(truth.vn_mps).any():
        return _check(False, None, within_s, "no true velocities in the ground truth to judge the hold by")
    worst = 0.0
    problems, judged = [], 0
    for i in holds:
        r = state.commands[i]
        start = float(r["sent_unix_s"])
        later = [float(c["sent_unix_s"]) for c in state.commands[i + 1:]]
        end = min(later) if later else start + 10.0 * within_s
        if end <= start + within_s:
            problems.append(f"the hold at {start - state.started_unix:.1f} s lasted under {within_s:g} s: not judged")
            continue
        for sysid in r.get("accepted", []):
            times, speed = truth.speeds(sysid)
            sel = (times >= start) & (times <= end)
            if not sel.any():
                problems.append(f"vehicle {sysid}: no ground truth during the hold")
                continue
            t, v = times[sel], speed[sel]
            fast = np.flatnonzero(v > speed_mps)
            stop_s = 0.0 if len(fast) == 0 else (float(t[fast[-1] + 1] - start) if fast[-1] + 1 < len(t) else math.inf)
            judged += 1
            worst = max(worst, stop_s)
            if stop_s > within_s:
                peak = float(np.max(v[t >= start + within_s])) if (t >= start + within_s).any() else float(np.max(v))
                problems.append(f"vehicle {sysid} " + (f"still at {peak:.2f} m/s {within_s:g} s after the hold"
                                                       if math.isfinite(stop_s) else "never stopped")
                                + (f" (stopped after {stop_s:.1f} s)" if math.isfinite(stop_s) else ""))
    ok = not problems and judged > 0
    detail = "; ".join(problems[:4]) if problems else (
        f"{judged} vehicle hold(s): every vehicle below {speed_mps:g} m/s within {worst:.2f} s of the hold "
        f"(limit {within_s:g} s) until the resume")
    return _check(ok, round(worst, 3) if math.isfinite(worst) else None, within_s, detail)
