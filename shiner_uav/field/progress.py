"""Live progress of a field run: a rich panel on a terminal, plain periodic lines otherwise."""

from __future__ import annotations

import time
from collections import Counter
from typing import IO, Any

import numpy as np

from shiner_uav.field.records import AIR_PHASES, FieldState


def snapshot(state: FieldState, darkest_ne_m: np.ndarray) -> dict[str, Any]:
    """The figures the progress shows: phase, step, airborne, median distance, neighbours, failsafes."""
    pts = state.latest_positions()
    median = float(np.median(np.hypot(*(pts - darkest_ne_m).T))) if len(pts) else None
    neighbours = state.neighbours_now()
    misses = sum(t.deadline_misses for t in state.tracks.values())
    stepped = sum(len(t.steps) for t in state.tracks.values())
    return {
        "elapsed_s": time.time() - state.started_unix,
        "phase": state.phase,
        "step": state.current_step(),
        "steps": state.steps,
        "vehicles": len(state.sysids),
        "airborne": len(state.armed_sysids()) if state.mock_events else state.phase_count(AIR_PHASES),
        "median_distance_m": median,
        "neighbours_mean": float(np.mean(neighbours)) if neighbours else None,
        "neighbours_min": int(min(neighbours)) if neighbours else None,
        "failsafes": len(state.failsafes()),
        "guided_timeouts": len(state.guided_timeouts()),
        "deadline_misses": misses,
        "steps_reported": stepped,
        "agents_done": sum(1 for t in state.tracks.values() if t.process_code is not None),
        "agent_phases": dict(Counter(t.phase for t in state.tracks.values()).most_common()),
    }


def plain_line(s: dict[str, Any]) -> str:
    """One progress line for logs and pipes."""
    med = f"{s['median_distance_m']:.1f} m" if s["median_distance_m"] is not None else "-"
    nb = f"{s['neighbours_mean']:.1f}" if s["neighbours_mean"] is not None else "-"
    return (f"field {s['elapsed_s']:6.1f}s  {s['phase']:<16} step {s['step']}/{s['steps']}  "
            f"airborne {s['airborne']}/{s['vehicles']}  median distance {med}  neighbours {nb}  "
            f"failsafes {s['failsafes']}  guided timeouts {s['guided_timeouts']}  "
            f"deadline misses {s['deadline_misses']}  agents: {_phases(s)}")


def _phases(s: dict[str, Any]) -> str:
    return ", ".join(f"{n} {phase}" for phase, n in s["agent_phases"].items())


class Progress:
    """Shows snapshots: `live` (rich, redrawn), `plain` (a line every interval_s and on phase changes), `off`."""

    def __init__(self, mode: str, stream: IO[str], title: str, interval_s: float = 5.0) -> None:
        self.mode = mode
        self.stream = stream
        self.title = title
        self.interval_s = interval_s
        self._last_plain = 0.0
        self._last_phase = ""
        self._live: Any = None

    def __enter__(self) -> Progress:
        if self.mode == "live":
            from rich.console import Console
            from rich.live import Live

            self._live = Live(console=Console(file=self.stream), refresh_per_second=4, transient=False)
            self._live.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._live is not None:
            self._live.__exit__(None, None, None)
            self._live = None

    def note(self, text: str) -> None:
        """A one-off message (orchestrator actions)."""
        if self.mode == "off":
            return
        if self._live is not None:
            self._live.console.print(text)
        else:
            print(f"field: {text}", file=self.stream, flush=True)

    def update(self, s: dict[str, Any]) -> None:
        if self.mode == "live" and self._live is not None:
            self._live.update(self._panel(s))
        elif self.mode == "plain":
            now = time.monotonic()
            if s["phase"] != self._last_phase or now - self._last_plain >= self.interval_s:
                self._last_phase = s["phase"]
                self._last_plain = now
                print(plain_line(s), file=self.stream, flush=True)

    def _panel(self, s: dict[str, Any]) -> Any:
        from rich.panel import Panel
        from rich.progress_bar import ProgressBar
        from rich.table import Table

        grid = Table.grid(padding=(0, 2))
        grid.add_column(style="bold")
        grid.add_column()
        grid.add_row("phase", s["phase"])
        bar = Table.grid(padding=(0, 1))
        bar.add_row(ProgressBar(total=max(1, s["steps"]), completed=s["step"], width=40),
                    f"step {s['step']} of {s['steps']}")
        grid.add_row("steps", bar)
        grid.add_row("airborne", f"{s['airborne']} of {s['vehicles']}")
        med = f"{s['median_distance_m']:.1f} m" if s["median_distance_m"] is not None else "-"
        grid.add_row("median distance to darkest", med)
        if s["neighbours_mean"] is not None:
            grid.add_row("neighbours per agent", f"mean {s['neighbours_mean']:.1f}, min {s['neighbours_min']}")
        else:
            grid.add_row("neighbours per agent", "-")
        style = "red" if s["failsafes"] or s["guided_timeouts"] else "green"
        grid.add_row("failsafes", f"[{style}]{s['failsafes']}[/]  (guided timeouts {s['guided_timeouts']})")
        grid.add_row("step deadline misses", f"{s['deadline_misses']} of {s['steps_reported']}")
        grid.add_row("agents finished", f"{s['agents_done']} of {s['vehicles']}")
        grid.add_row("agent phases", _phases(s))
        return Panel(grid, title=f"{self.title}  {s['elapsed_s']:.0f} s", expand=False)
