"""The field test's numbers: convergence per step, the simulator's envelope, and the summary.

Distances are to the field's darkest point, in metres, from the mock's ground
truth at the moments the agents started each step (the agents' own reports
where the truth is missing). The envelope is the simulator as flown
(shiner_uav.sim.flight: the agents' own setpoint limits and the autopilot's
response to them) started from the same positions with the same rule, over the
run's own noise seed (its twin) and `envelope_seeds` more, drawn per agent as
the live agents draw.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from shiner_uav.core.params import RuleParams
from shiner_uav.field.records import FieldState, Truth, step_positions, step_times_unix
from shiner_uav.sim.flight import FlightModel, VehicleResponse, simulate_flown_seeds
from shiner_uav.sim.metrics import convergence_series
from shiner_uav.sim.simulator import per_agent_noise


def radius_key(radius_m: float) -> str:
    """The summary's key for a radius: "20" for 20.0 m, "2.5" for 2.5 m."""
    return f"{radius_m:g}"


def truth_offset_s(state: FieldState, truth: Truth) -> float | None:
    """Seconds to add to the mock's time_s to get unix time, from events both sides saw.

    The agents log "phase: takeoff" (unix time) when they command the take-off the
    mock logs as "takeoff" (mock time); the median difference aligns the clocks
    within a few milliseconds. None when nothing matches.
    """
    if len(truth.time_s) and float(np.median(truth.time_s)) > 1e9:
        return 0.0  # already unix time (load_truth applied the mocks' own offsets)
    diffs = []
    for ev in state.events_of(("takeoff",)):
        track = state.tracks.get(int(ev.get("sysid", 0)))
        if track is not None and "takeoff" in track.phase_times and "time_s" in ev:
            diffs.append(track.phase_times["takeoff"] - float(ev["time_s"]))
    return float(np.median(diffs)) if diffs else None


@dataclass(frozen=True)
class Convergence:
    """(steps + 1, N, 2) positions at the start of each step and after the last, and their metrics."""

    positions_m: np.ndarray
    median_distance_m: np.ndarray  # (steps + 1,)
    fraction_within: dict[str, np.ndarray]  # radius key -> (steps + 1,)
    source: str  # "truth" | "agents"


def field_convergence(state: FieldState, truth: Truth | None, darkest_ne_m: np.ndarray,
                      dt_s: float, radii_m: Sequence[float]) -> Convergence:
    """Per-step convergence of the flown swarm (vehicles with no data are left out)."""
    steps = state.steps
    reported = step_positions(state, steps)
    positions = np.full((steps + 1, len(state.sysids), 2), np.nan)
    positions[:steps] = reported
    source = "agents"
    offset = truth_offset_s(state, truth) if truth is not None and len(truth.time_s) else None
    if truth is not None and offset is not None:
        times = step_times_unix(state, steps, dt_s)
        if np.all(np.isfinite(times)):
            from_truth = truth.positions_at(state.sysids, times - offset)
            have = np.isfinite(from_truth)
            positions = np.where(have, from_truth, positions)
            source = "truth"
    if source == "agents" and steps > 0:
        positions[steps] = positions[steps - 1]  # no truth: the last reported position stands in
    return _metrics(positions, darkest_ne_m, radii_m, source)


def _metrics(positions: np.ndarray, darkest_ne_m: np.ndarray, radii_m: Sequence[float], source: str) -> Convergence:
    d = np.hypot(positions[..., 0] - darkest_ne_m[0], positions[..., 1] - darkest_ne_m[1])
    with np.errstate(invalid="ignore"):
        median = np.array([np.nanmedian(row) if np.isfinite(row).any() else np.nan for row in d])
        fractions = {}
        for r in radii_m:
            counts = np.isfinite(d).sum(axis=1)
            within = np.where(np.isfinite(d), d <= r, False).sum(axis=1)
            fractions[radius_key(r)] = np.where(counts > 0, within / np.maximum(counts, 1), np.nan)
    return Convergence(positions_m=positions, median_distance_m=median, fraction_within=fractions, source=source)


@dataclass(frozen=True)
class Envelope:
    """The flown simulator's metrics: (runs, steps + 1) arrays over the twin (run 0, the field run's own
    seed) and the other seeds, and the twin's history."""

    seeds: list[int]
    median_distance_m: np.ndarray
    fraction_within: dict[str, np.ndarray]
    twin_median_distance_m: np.ndarray  # the simulator with the field run's own seed
    twin_history_m: np.ndarray  # (steps + 1, N, 2)


def vehicle_response(autopilot: str, params: dict[str, float]) -> VehicleResponse:
    """How the mock autopilot follows velocity setpoints with these parameters (its defaults otherwise):
    ArduCopter GUIDED WPNAV_SPEED / WPNAV_ACCEL (cm/s, cm/s^2), PX4 MPC_XY_VEL_MAX / MPC_ACC_HOR, MOCK_TAU_S."""
    from mock_vehicle.params import ARDUPILOT, PX4

    table = PX4 if autopilot == "px4" else ARDUPILOT

    def p(name: str) -> float:
        return float(params.get(name, table[name][0]))

    if autopilot == "px4":
        speed, accel = p("MPC_XY_VEL_MAX"), p("MPC_ACC_HOR")
    else:
        speed, accel = p("WPNAV_SPEED") / 100.0, p("WPNAV_ACCEL") / 100.0
    return VehicleResponse(tau_s=max(0.02, p("MOCK_TAU_S")), speed_max_mps=max(0.2, speed),
                           accel_max_mps2=max(0.5, accel))


def sim_envelope(field: Any, params: RuleParams, start_m: np.ndarray, steps: int, sysids: Sequence[int],
                 seed: int, n_seeds: int, radii_m: Sequence[float], model: FlightModel) -> Envelope:
    """Fly the simulator from start_m with the run's own seed and n_seeds more (seed+1 ...)."""
    darkest = np.asarray(field.darkest_ne_m, dtype=float)
    seeds = [seed] + [seed + 1 + j for j in range(n_seeds)]
    histories = simulate_flown_seeds(start_m, field, params, steps,
                                     [per_agent_noise(s, list(sysids)) for s in seeds], model)
    series = convergence_series(histories, darkest, list(radii_m))
    fractions = {radius_key(r): series[f"fraction_within/{r}"] for r in radii_m}
    return Envelope(seeds=seeds, median_distance_m=series["median_distance"], fraction_within=fractions,
                    twin_median_distance_m=series["median_distance"][0], twin_history_m=histories[0])


def _spread(values: np.ndarray) -> dict[str, float]:
    return {"mean": float(np.mean(values)), "min": float(np.min(values)), "max": float(np.max(values)),
            "p5": float(np.percentile(values, 5)), "p95": float(np.percentile(values, 95))}


def envelope_check(conv: Convergence, env: Envelope, radius_m: float) -> dict[str, Any]:
    """Where the field's end-of-run median distance and fraction within radius_m fall in the flown
    simulator's spread (min-max over the twin and the other seeds)."""
    key = radius_key(radius_m)
    med = _spread(env.median_distance_m[:, -1])
    frac = _spread(env.fraction_within[key][:, -1]) if key in env.fraction_within else None
    field_med = float(conv.median_distance_m[-1])
    field_frac = float(conv.fraction_within[key][-1]) if key in conv.fraction_within else float("nan")
    med_inside = bool(med["min"] <= field_med <= med["max"])
    frac_inside = bool(frac is not None and frac["min"] <= field_frac <= frac["max"])
    ends = env.median_distance_m[:, -1]
    return {
        "model": "flown (agent setpoint limits + autopilot response)",
        "seeds": len(env.seeds),
        "radius_m": radius_m,
        "median_distance_end_m": med,
        "fraction_within_end": frac,
        "field_median_distance_end_m": field_med,
        "field_fraction_within_end": field_frac,
        "twin_median_distance_end_m": float(env.twin_median_distance_m[-1]),
        "median_inside": med_inside,
        "fraction_inside": frac_inside,
        "field_median_rank": float(np.mean(ends < field_med)),  # fraction of sim runs ending closer
        "inside": med_inside and frac_inside,
    }


def percentiles(values: Sequence[float], qs: Sequence[float] = (50, 99)) -> dict[str, float | None]:
    """{"p50": .., "p99": ..} of values (None when empty)."""
    arr = np.asarray(list(values), dtype=float)
    return {f"p{q:g}": (float(np.percentile(arr, q)) if arr.size else None) for q in qs}
