"""Pictures and the short report of a field run (matplotlib, Agg backend)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from shiner_uav.field.analysis import Convergence, Envelope, radius_key
from shiner_uav.field.records import Truth
from shiner_uav.field.scenario import Scenario


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _extent(scenario: Scenario, points: np.ndarray) -> tuple[float, float, float, float]:
    """(n_min, n_max, e_min, e_max) covering the points, the darkest point and the fence."""
    pts = [np.asarray(points, dtype=float).reshape(-1, 2), np.asarray(scenario.field.darkest_ne_m).reshape(1, 2)]
    fence = scenario.spec.fence
    if fence.kind == "circle":
        c = np.array(fence.center_ne_m)
        pts.append(np.array([c - fence.radius_m, c + fence.radius_m]))
    elif fence.kind == "polygon":
        pts.append(np.array(fence.vertices_ne_m))
    allp = np.concatenate([p[np.all(np.isfinite(p), axis=1)] for p in pts])
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    pad = 0.05 * float(np.max(hi - lo) or 1.0)
    return lo[0] - pad, hi[0] + pad, lo[1] - pad, hi[1] + pad


def _draw_world(ax: Any, scenario: Scenario, extent: tuple[float, float, float, float]) -> None:
    """Brightness as a grey background (dark is dark), the darkest point, and the fence. x = east, y = north."""
    n0, n1, e0, e1 = extent
    nn, ee = np.meshgrid(np.linspace(n0, n1, 160), np.linspace(e0, e1, 160), indexing="ij")
    b = scenario.field.brightness(np.stack([nn, ee], axis=-1))
    ax.imshow(b, origin="lower", extent=(e0, e1, n0, n1), cmap="gray", alpha=0.55, aspect="equal")
    d = np.asarray(scenario.field.darkest_ne_m)
    ax.plot(d[1], d[0], marker="*", color="gold", markeredgecolor="k", markersize=14, zorder=5)
    fence = scenario.spec.fence
    plt = _plt()
    if fence.kind == "circle":
        ax.add_patch(plt.Circle((fence.center_ne_m[1], fence.center_ne_m[0]), fence.radius_m, fill=False,
                                color="tab:red", linestyle="--", linewidth=1.2))
    elif fence.kind == "polygon":
        v = np.array(fence.vertices_ne_m + fence.vertices_ne_m[:1])
        ax.plot(v[:, 1], v[:, 0], "--", color="tab:red", linewidth=1.2)
    ax.set_xlim(e0, e1)
    ax.set_ylim(n0, n1)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")


def snapshots_png(path: Path, scenario: Scenario, conv: Convergence) -> list[int]:
    """Swarm at the start, middle and end of the run (like Fig. 2); the steps drawn."""
    plt = _plt()
    steps = len(conv.positions_m) - 1
    ks = [0, steps // 2, steps]
    extent = _extent(scenario, conv.positions_m[np.isfinite(conv.positions_m[..., 0])])
    fig, axes = plt.subplots(1, 3, figsize=(15, 5.2))
    r = scenario.spec.rule.radius_m
    for ax, k in zip(axes, ks):
        _draw_world(ax, scenario, extent)
        p = conv.positions_m[k]
        ax.scatter(p[:, 1], p[:, 0], s=14, color="tab:blue", edgecolor="k", linewidth=0.3, zorder=4)
        med = conv.median_distance_m[k]
        frac = conv.fraction_within.get(radius_key(r), np.full(steps + 1, np.nan))[k]
        label = "start" if k == 0 else ("end" if k == steps else "middle")
        ax.set_title(f"{label}: step {k}  (median {med:.1f} m, {100 * frac:.0f}% within {r:g} m)")
    fig.suptitle(f"{scenario.name}: {len(conv.positions_m[0])} vehicles, ground truth ({conv.source})")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return ks


def convergence_png(path: Path, scenario: Scenario, conv: Convergence, env: Envelope | None) -> None:
    """Median distance and fraction within the rule's radius against step, over the simulator's envelope."""
    plt = _plt()
    steps = np.arange(len(conv.median_distance_m))
    r = scenario.spec.rule.radius_m
    key = radius_key(r)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(13, 4.8))
    for ax, field_y, sim_y, ylabel in (
        (a1, conv.median_distance_m, None if env is None else env.median_distance_m, "median distance to darkest (m)"),
        (a2, conv.fraction_within.get(key), None if env is None else env.fraction_within.get(key),
         f"fraction within {r:g} m"),
    ):
        if sim_y is not None:
            ax.fill_between(steps, sim_y.min(axis=0), sim_y.max(axis=0), color="tab:gray", alpha=0.25,
                            label=f"simulator min-max ({len(sim_y)} seeds)")
            ax.fill_between(steps, np.percentile(sim_y, 5, axis=0), np.percentile(sim_y, 95, axis=0),
                            color="tab:gray", alpha=0.3, label="simulator 5-95%")
            ax.plot(steps, sim_y.mean(axis=0), color="k", linewidth=1, label="simulator mean")
        if field_y is not None:
            ax.plot(steps, field_y, color="tab:blue", linewidth=2, label="field (mock vehicles)")
        ax.set_xlabel("step")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    if env is not None:
        a1.plot(steps, env.twin_median_distance_m, "--", color="tab:orange", linewidth=1,
                label="simulator, same seed")
    a1.legend(fontsize=8)
    fig.suptitle(f"{scenario.name}: convergence, field vs simulator")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def tracks_png(path: Path, scenario: Scenario, truth: Truth) -> None:
    """Every vehicle's ground-truth track over the whole flight."""
    plt = _plt()
    pts = np.stack([truth.north_m, truth.east_m], axis=-1)
    fig, ax = plt.subplots(figsize=(7, 7))
    _draw_world(ax, scenario, _extent(scenario, pts))
    for i in truth.sysids:
        _, p = truth.track(i)
        ax.plot(p[:, 1], p[:, 0], linewidth=0.7)
        ax.plot(p[-1, 1], p[-1, 0], "o", markersize=3, color="k")
    ax.set_title(f"{scenario.name}: ground-truth tracks")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def animation_gif(path: Path, scenario: Scenario, truth: Truth, offset_s: float, t0_unix: float,
                  t1_unix: float, fps: int = 10, frame_s: float = 1.0) -> int:
    """An animated GIF of the swarm from t0 to t1 (unix), one frame per frame_s; frames written."""
    plt = _plt()
    from matplotlib.animation import PillowWriter

    times = np.arange(t0_unix, t1_unix + 1e-9, frame_s)
    ids = truth.sysids
    pos = truth.positions_at(ids, times - offset_s)
    fig, ax = plt.subplots(figsize=(6, 6))
    _draw_world(ax, scenario, _extent(scenario, pos[np.isfinite(pos[..., 0])]))
    dots = ax.scatter([], [], s=14, color="tab:blue", edgecolor="k", linewidth=0.3, zorder=4)
    title = ax.set_title("")
    writer = PillowWriter(fps=fps)
    with writer.saving(fig, str(path), dpi=80):
        for t, p in zip(times, pos):
            ok = np.isfinite(p[:, 0])
            dots.set_offsets(np.c_[p[ok, 1], p[ok, 0]] if ok.any() else np.empty((0, 2)))
            title.set_text(f"{scenario.name}: t = {t - t0_unix:.0f} s")
            writer.grab_frame()
    plt.close(fig)
    return len(times)


def _fmt(v: Any, digits: int = 2) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def report_md(path: Path, scenario: Scenario, summary: dict[str, Any], images: list[str]) -> None:
    """A short human-readable report of the run."""
    s = summary
    spec = scenario.spec
    lines = [
        f"# Field test `{scenario.name}`",
        "",
        spec.description,
        "",
        f"- Scale: {spec.scale or 'metres'}",
        f"- {s['vehicles']} vehicles ({s['autopilot']}, {s['backend']}), {s['steps']} steps of {s['dt_s']:g} s "
        f"({s['real_time_s']:g} s of swarming), seed {s['seed']}, {s['mock_processes']} mock process(es), "
        f"Zenoh {s['zenoh']}, {'signed (--secure)' if (s.get('security') or {}).get('secure') else 'unsigned'}",
        f"- Rule: C1 = {spec.rule.c1:g}, C2 = {spec.rule.c2_m:g} m, r = {spec.rule.radius_m:g} m, "
        f"w = {spec.rule.weight:g}, s = {spec.rule.spacing_m:g} m",
        f"- **Result: exit {s['exit_code']}: {s['exit_reason']}**",
    ]
    first = s.get("first_failure")
    if first:
        when = f"t = {first['t_s']:.1f} s" if first.get("t_s") is not None else "at the end"
        who = f", vehicle {first['sysid']}" if first.get("sysid") else ""
        lines.append(f"- **First failure** ({when}{who}): {first['what']}: {first['detail']}")
    lines += [
        "",
        "## Verdict",
        "",
        "| check | ok | value | threshold | detail |",
        "|---|---|---|---|---|",
    ]
    for name, c in s.get("verdict", {}).items():
        lines.append(f"| {name} | {'PASS' if c['ok'] else '**FAIL**'} | {_fmt(c['value'])} | {_fmt(c['threshold'])} | "
                     f"{str(c['detail']).replace('|', '/')} |")
    lines += [
        "",
        "## Figures",
        "",
        "| figure | value |",
        "|---|---|",
        f"| landed and disarmed | {s['landed']} / {s['vehicles']} |",
        f"| failsafes (unexpected) | {len(s['failsafes'])} ({len(s['unexpected'])}) |",
        f"| guided timeouts | {s['guided_timeouts']} |",
        f"| step deadline misses | {s['step_deadline_misses']} of {s['steps_reported']} |",
        f"| median distance to darkest, start -> end | {_fmt(s['median_distance_start_m'], 1)} m -> "
        f"{_fmt(s['median_distance_end_m'], 1)} m |",
    ]
    for k, v in s["fraction_within"].items():
        lines.append(f"| fraction within {k} m, start -> end | {_fmt(s['fraction_within_start'].get(k))} -> {_fmt(v)} |")
    age = s["neighbour_age_s"]
    lines += [
        f"| neighbours per agent (mean) | {_fmt(s['neighbours_mean'], 1)} |",
        f"| neighbour-state age used p50 / p99 | {_fmt(age['p50'], 3)} s / {_fmt(age['p99'], 3)} s |",
        f"| wall time | {_fmt(s['timings_s'].get('wall_s'), 1)} s |",
    ]
    env = s.get("sim_envelope")
    if env:
        med, frac = env["median_distance_end_m"], env["fraction_within_end"] or {}
        lines += [
            "",
            "## Truth check: field vs simulator",
            "",
            f"The simulator as flown (the agents' setpoint limits and the autopilot's response), started from the "
            f"field's positions at step 0 with the same rule, over {env['seeds']} noise seeds (the run's own and "
            f"more; agent-wise draws as the live agents make):",
            "",
            "| at the end | field | simulator mean | simulator min - max | inside |",
            "|---|---|---|---|---|",
            f"| median distance (m) | {_fmt(env['field_median_distance_end_m'], 1)} | {_fmt(med['mean'], 1)} | "
            f"{_fmt(med['min'], 1)} - {_fmt(med['max'], 1)} | {'yes' if env['median_inside'] else 'NO'} |",
            f"| fraction within {env['radius_m']:g} m | {_fmt(env['field_fraction_within_end'])} | "
            f"{_fmt(frac.get('mean'))} | {_fmt(frac.get('min'))} - {_fmt(frac.get('max'))} | "
            f"{'yes' if env['fraction_inside'] else 'NO'} |",
            "",
            f"Simulator with the field run's own seed: median distance {_fmt(env['twin_median_distance_end_m'], 1)} m "
            f"at the end; {100 * env['field_median_rank']:.0f}% of the simulator's runs end closer than the field.",
        ]
    from shiner_uav.field.report_ops import attack_md, commands_md, security_md

    lines += commands_md(s) + security_md(s) + attack_md(s)
    if s["failsafes"]:
        lines += ["", "## Failsafes", ""]
        lines += [f"- sysid {f['sysid']}: {f['source']} {f['kind']} {f.get('action', '')}".rstrip() for f in s["failsafes"][:50]]
    if s.get("injections"):
        lines += ["", "## Injected faults", ""]
        lines += [f"- {j['action']}" + (f" vehicle {j['sysid']}" if j["sysid"] else "") + (f" to {j['mode']}" if j["mode"] else "")
                  + (f" at step {j['step']}" if j["step"] is not None else "") for j in s["injections"]]
    met = s.get("verdict", {}).get("expected", {}).get("met") or []
    if met:
        lines += ["", "## Expectations", ""] + [f"- {'met' if x['ok'] else '**NOT MET**'}: {x['expect']}: {x['why']}"
                                                for x in met]
    if s["notes"]:
        lines += ["", "## Orchestrator notes", ""] + [f"- {n}" for n in s["notes"]]
    lines += ["", "## Pictures", ""] + [f"![{img}]({img})" for img in images]
    lines += ["", "Files: `summary.json`, `mock/truth-*.csv` (ground truth), `mock/events-*.jsonl`, "
              "`agents/<sysid>/` (flight record, log, tlog), `agent.toml`, `field.toml`.", ""]
    path.write_text("\n".join(lines))
