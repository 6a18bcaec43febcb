"""One field test from start to report: fly, then analyse, compare with the simulator, write --out."""

from __future__ import annotations

import asyncio
import time
from typing import Any

import numpy as np

from shiner_uav.agent.config import agent_config_from_dict
from shiner_uav.field.analysis import (Convergence, Envelope, field_convergence, sim_envelope, truth_offset_s,
                                       vehicle_response)
from shiner_uav.field.orchestrator import FieldOptions, Orchestrator, RunResult
from shiner_uav.field.output import write_json
from shiner_uav.field.progress import Progress
from shiner_uav.field.records import Truth, load_truth, mock_clock_offset_s, step_times_unix
from shiner_uav.field.report import animation_gif, convergence_png, report_md, snapshots_png, tracks_png
from shiner_uav.field.scenario import Scenario, agent_config_table
from shiner_uav.field.summary import build_summary
from shiner_uav.sim.flight import FlightModel, InfoAge


def flight_model(scenario: Scenario, vehicles: int, autopilot: str) -> FlightModel:
    """What flying does to this scenario's steps: the agents' limits and fence, the mock's response, and
    how old the agents' information is (half a period of the telemetry, bus and sensor streams)."""
    spec = scenario.spec
    cfg = agent_config_from_dict(agent_config_table(scenario, vehicles), f"{scenario.path}: agent config")
    return FlightModel(dt_s=spec.rule.dt_s, limits=cfg.limits, fence=cfg.fence,
                       vehicle=vehicle_response(autopilot, dict(spec.mock.params)),
                       age=InfoAge.of_rates(cfg.telemetry.stream_rate_hz, cfg.bus.publish_rate_hz,
                                            spec.mock.sensor_rate_hz))


def analyse(scenario: Scenario, opts: FieldOptions, result: RunResult) -> tuple[Truth, Convergence, Envelope | None]:
    """Ground truth, the flown convergence curve and the simulator's envelope from the same start."""
    spec = scenario.spec
    offsets = [mock_clock_offset_s(p) for p in result.events_paths]
    truth = load_truth(result.truth_paths, offsets if all(o is not None for o in offsets) else None)
    radii = sorted(set(list(spec.radii_m) + [spec.rule.radius_m]))
    darkest = np.asarray(scenario.field.darkest_ne_m, dtype=float)
    conv = field_convergence(result.state, truth, darkest, spec.rule.dt_s, radii)
    env = None
    start = conv.positions_m[0]
    wanted = spec.verdict.convergence == "envelope" or spec.envelope_seeds > 0
    if wanted and opts.steps > 0 and np.isfinite(start).any():
        start = np.where(np.isfinite(start), start, result.spawn_ne_m)
        env = sim_envelope(scenario.field, spec.rule.params(), start, opts.steps, result.state.sysids,
                           opts.seed, spec.envelope_seeds, radii, flight_model(scenario, opts.vehicles, opts.autopilot))
    return truth, conv, env


def run_field(scenario: Scenario, opts: FieldOptions, animate: bool = False) -> dict[str, Any]:
    """Fly the scenario, write every output into opts.out, and return the summary."""
    opts.out.mkdir(parents=True, exist_ok=True)
    with Progress(opts.progress, opts.progress_stream, f"shiner-uav field {scenario.name}") as progress:
        orch = Orchestrator(scenario, opts)
        result = asyncio.run(orch.run(progress))
        progress.note(f"flight over after {result.timings.get('wall_s', 0):.1f} s; analysing")
    t0 = time.monotonic()
    truth, conv, env = analyse(scenario, opts, result)
    summary = build_summary(scenario, opts, result, truth, conv, env)
    images = []
    if np.isfinite(conv.positions_m).any():
        snapshots_png(opts.out / "snapshots.png", scenario, conv)
        convergence_png(opts.out / "convergence.png", scenario, conv, env)
        images += ["snapshots.png", "convergence.png"]
    if len(truth.time_s):
        tracks_png(opts.out / "tracks.png", scenario, truth)
        images.append("tracks.png")
    offset = truth_offset_s(result.state, truth) if len(truth.time_s) else None
    if animate and offset is not None and len(truth.time_s):
        times = step_times_unix(result.state, opts.steps, scenario.spec.rule.dt_s)
        t_end = float(truth.time_s.max()) + offset
        t_start = float(times[0]) - 10.0 if np.isfinite(times[0]) else float(truth.time_s.min()) + offset
        frame_s = max(0.5, (t_end - t_start) / 300)
        animation_gif(opts.out / "swarm.gif", scenario, truth, offset, t_start, t_end, frame_s=frame_s)
        images.append("swarm.gif")
    summary["timings_s"]["analysis_s"] = time.monotonic() - t0
    summary["out"] = str(opts.out)
    write_json(opts.out / "summary.json", summary)
    report_md(opts.out / "report.md", scenario, summary, images)
    return summary

