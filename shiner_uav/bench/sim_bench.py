"""Speed of the vectorised simulator at the paper's density, on one core.

The swarm is the paper's Fig. 2 set-up scaled up at constant density: N agents
uniform on a square of side sqrt(N / 100) m (100 agents per square metre, so with
r = 0.2 m each agent has about a dozen neighbours, pi r^2 * 100 = 12.6), the rule
of configs/scenarios/paper-fig2.toml (C1 = C2 = 0.1, r = 0.2, w = 20, s = 0.08),
and the paper's cone field |p - rho| scaled by 1 / side (at N = 100 it is the
paper's field exactly; at larger N the brightness, hence the step length, spans
the paper's range instead of growing with the square).

A timed step is what the simulator does per step: draw the noise (core.rule.draw_noise)
and advance every agent (shiner_uav.sim.simulator.swarm_step: neighbour search,
offsets, brightness, core.rule.shiner_step). Every timed step starts from the same
start positions with fresh noise: with w = 20 the swarm contracts as it runs (at
N = 1000 the neighbours per agent grow from 12 to ~60 in a hundred steps), and the
benchmark is meant at the paper's density, not at whatever density a long run reaches.
The dense O(N^2) oracle is timed the same way with the simulator's neighbour search
swapped for core.neighbours.dense_neighbour_pairs: dense_oracle_ratio_at_1000 is
(dense step time) / (fast step time), > 1 when the oracle is slower, and
dense_oracle_search_ratio_at_1000 the same for the neighbour search alone.
Times are medians over the timed steps; agent_steps_per_s = N / median step time.
"""

from __future__ import annotations

import math
import os
import platform
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from typing import Callable, Iterator

DENSITY_PER_M2 = 100.0
DEFAULT_SIZES = (100, 1_000, 10_000, 100_000)
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS")


@contextmanager
def one_core() -> Iterator[str]:
    """Run the block on one core; yields a note saying how, and undoes it afterwards.

    Thread-pool variables are set to 1 (they only bind libraries loaded after
    this point), threadpoolctl limits already-loaded BLAS/OpenMP pools if it is
    installed, and the CPU affinity pins every thread of the process to one CPU,
    which holds whatever was imported before.
    """
    notes = ["OMP/OPENBLAS/MKL_NUM_THREADS=1"]
    saved_env = {var: os.environ.get(var) for var in _THREAD_VARS}
    for var in _THREAD_VARS:
        os.environ[var] = "1"
    limits = None
    try:
        from threadpoolctl import threadpool_limits

        limits = threadpool_limits(1)
        notes.append("threadpoolctl limits=1")
    except ImportError:
        notes.append("threadpoolctl not installed")
    saved_cpus = None
    if hasattr(os, "sched_setaffinity"):
        saved_cpus = os.sched_getaffinity(0)
        cpu = min(saved_cpus)
        os.sched_setaffinity(0, {cpu})
        notes.append(f"affinity pinned to CPU {cpu}")
    try:
        yield "; ".join(notes)
    finally:
        if saved_cpus is not None:
            os.sched_setaffinity(0, saved_cpus)
        if limits is not None:
            limits.restore_original_limits()
        for var, value in saved_env.items():
            if value is None:
                os.environ.pop(var, None)
            else:
                os.environ[var] = value


def cpu_model() -> str:
    """The CPU's model name (Linux /proc/cpuinfo), or platform.processor()."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


@dataclass
class SizeResult:
    """Timings of one swarm size. Times in seconds unless the name says otherwise."""

    n: int
    side_m: float
    steps: int
    median_step_s: float
    agent_steps_per_s: float
    ns_per_agent_step: float
    mean_neighbours: float
    mean_neighbours_after_step: float
    phases_ms: dict[str, float] = field(default_factory=dict)


def paper_swarm(n: int, seed: int):
    """(positions (n, 2), field, params, rng) of the scaled Fig. 2 set-up."""
    import numpy as np

    from shiner_uav.core.fields import ConeField
    from shiner_uav.sim.scenario import load_scenario

    params = load_scenario("paper-fig2").rule
    side_m = math.sqrt(n / DENSITY_PER_M2)
    rng = np.random.default_rng(np.random.SeedSequence([seed, n]))
    positions = rng.uniform(-side_m / 2, side_m / 2, size=(n, 2))
    return positions, ConeField(centre_ne_m=(0.0, 0.0), slope=1.0 / side_m), params, rng


def mean_neighbours(positions, radius_m: float) -> float:
    """Average number of neighbours per agent within radius_m."""
    from shiner_uav.core.neighbours import neighbour_pairs

    owner, _ = neighbour_pairs(positions, radius_m)
    return len(owner) / max(1, len(positions))


def _time_steps(
    step: Callable, positions, field_, params, rng, steps: int, min_time_s: float
) -> tuple[list[float], object]:
    """Wall times of at least `steps` steps (and min_time_s in all), each from `positions`.

    Returns the times and the positions after the last step.
    """
    from shiner_uav.core.rule import draw_noise

    n = len(positions)
    after = step(positions, field_, params, draw_noise(rng, n))  # warm-up, untimed
    times: list[float] = []
    clock = time.perf_counter
    begin = clock()
    while len(times) < steps or clock() - begin < min_time_s:
        t0 = clock()
        after = step(positions, field_, params, draw_noise(rng, n))
        times.append(clock() - t0)
    return times, after


def _median(values: list[float]) -> float:
    ordered = sorted(values)
    mid = len(ordered) // 2
    return ordered[mid] if len(ordered) % 2 else 0.5 * (ordered[mid - 1] + ordered[mid])


def phase_times_ms(positions, field_, params, rng, repeats: int = 5) -> dict[str, float]:
    """Median milliseconds of each part of a step, timed one by one (for profiling)."""
    from shiner_uav.core import neighbours
    from shiner_uav.core.rule import draw_noise, shiner_step

    n = len(positions)
    out: dict[str, float] = {}

    def timed(name: str, fn: Callable):
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            value = fn()
            times.append(time.perf_counter() - t0)
        out[name] = round(_median(times) * 1e3, 4)
        return value

    owner, other = timed("neighbour_pairs", lambda: neighbours.neighbour_pairs(positions, params.radius_m))
    offsets = timed("pair_offsets", lambda: neighbours.pair_offsets(positions, owner, other))
    brightness = timed("brightness", lambda: field_.brightness(positions))
    noise = timed("draw_noise", lambda: draw_noise(rng, n))
    timed("shiner_step", lambda: shiner_step(brightness, owner, offsets, params, noise))
    return out


@contextmanager
def dense_neighbour_search() -> Iterator[None]:
    """Within the block the simulator's neighbour search is the dense O(N^2) oracle."""
    from shiner_uav.core import neighbours
    from shiner_uav.sim import simulator

    fast = simulator.neighbour_pairs
    simulator.neighbour_pairs = neighbours.dense_neighbour_pairs
    try:
        yield
    finally:
        simulator.neighbour_pairs = fast


def bench_size(n: int, steps: int, seed: int, min_time_s: float, phases: bool = True) -> SizeResult:
    """Time full simulator steps for n agents at the paper's density."""
    from shiner_uav.sim.simulator import swarm_step

    positions, field_, params, rng = paper_swarm(n, seed)
    start_neighbours = mean_neighbours(positions, params.radius_m)
    times, after = _time_steps(swarm_step, positions, field_, params, rng, steps, min_time_s)
    median_s = _median(times)
    result = SizeResult(
        n=n,
        side_m=round(math.sqrt(n / DENSITY_PER_M2), 6),
        steps=len(times),
        median_step_s=median_s,
        agent_steps_per_s=n / median_s,
        ns_per_agent_step=median_s / n * 1e9,
        mean_neighbours=round(start_neighbours, 3),
        mean_neighbours_after_step=round(mean_neighbours(after, params.radius_m), 3),
    )
    if phases:
        result.phases_ms = phase_times_ms(positions, field_, params, rng)
    return result


def bench_dense(n: int, steps: int, seed: int, min_time_s: float) -> float:
    """Median seconds of one full simulator step with the dense oracle neighbour search."""
    from shiner_uav.sim import simulator

    positions, field_, params, rng = paper_swarm(n, seed)
    with dense_neighbour_search():
        times, _ = _time_steps(simulator.swarm_step, positions, field_, params, rng, steps, min_time_s)
    return _median(times)


def search_ratio(n: int, seed: int, repeats: int = 7) -> float:
    """(dense_neighbour_pairs time) / (neighbour_pairs time) on the start swarm of size n."""
    from shiner_uav.core.neighbours import dense_neighbour_pairs, neighbour_pairs

    positions, _, params, _ = paper_swarm(n, seed)

    def median_time(search: Callable) -> float:
        search(positions, params.radius_m)  # warm-up
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            search(positions, params.radius_m)
            times.append(time.perf_counter() - t0)
        return _median(times)

    return median_time(dense_neighbour_pairs) / median_time(neighbour_pairs)


def run_benchmark(
    sizes: tuple[int, ...] = DEFAULT_SIZES,
    steps: int = 20,
    seed: int = 1,
    min_time_s: float = 0.3,
    dense_n: int | None = 1_000,
    limit_cores: bool = True,
) -> dict:
    """The whole benchmark as a JSON-ready dict (see the module docstring)."""
    if not limit_cores:
        return _run(sizes, steps, seed, min_time_s, dense_n, "not limited")
    with one_core() as note:
        return _run(sizes, steps, seed, min_time_s, dense_n, note)


def _run(sizes: tuple[int, ...], steps: int, seed: int, min_time_s: float, dense_n: int | None, note: str) -> dict:
    import numpy as np
    import scipy

    results = [bench_size(n, steps, seed, min_time_s) for n in sizes]
    by_n = {r.n: r for r in results}
    report: dict = {
        "benchmark": "sim",
        "density_per_m2": DENSITY_PER_M2,
        "one_core": note,
        "cpu": cpu_model(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "results": [asdict(r) for r in results],
    }
    if dense_n is not None:
        fast = by_n.get(dense_n) or bench_size(dense_n, steps, seed, min_time_s, phases=False)
        dense_s = bench_dense(dense_n, max(3, steps // 4), seed, min_time_s / 2)
        report[f"dense_oracle_step_s_at_{dense_n}"] = dense_s
        report[f"dense_oracle_ratio_at_{dense_n}"] = dense_s / fast.median_step_s
        report[f"dense_oracle_search_ratio_at_{dense_n}"] = search_ratio(dense_n, seed)
    if 1_000 in by_n:
        base = by_n[1_000].ns_per_agent_step
        for r in report["results"]:
            r["time_per_agent_vs_1000"] = r["ns_per_agent_step"] / base
    return report
