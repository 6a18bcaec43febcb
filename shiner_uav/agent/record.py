"""The flight record: one JSON line per step (and per event), enough to replay every step.

Line types: {"type": "header", ...} first (sysid, seed, rule params, dt); then
{"type": "step", ...} with the step's time, own state, the neighbours offered (and which
were used), brightness, the random draws and the setpoint sent; {"type": "event", ...}
for log events. `replay` recomputes every step's displacement from the record alone.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import IO, Any

import msgspec
import numpy as np

from shiner_uav.agent.controller import rule_displacement
from shiner_uav.core.params import RuleParams
from shiner_uav.core.randomness import agent_rng
from shiner_uav.core.rule import Noise, draw_noise


class FlightRecorder:
    """Writes DIR/sysid-<i>.jsonl, flushed after every line (a crash loses at most one line)."""

    def __init__(self, directory: str | Path, sysid: int) -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.path = self.directory / f"sysid-{sysid}.jsonl"
        self._fh: IO[str] | None = self.path.open("w", encoding="utf-8")

    @staticmethod
    def tlog_path(directory: str | Path, sysid: int) -> Path:
        """Where the link writes its MAVLink tlog for this run."""
        return Path(directory) / f"sysid-{sysid}.tlog"

    def header(self, *, sysid: int, seed: int, params: RuleParams, dt_s: float, config: Any) -> None:
        self._write({"type": "header", "version": 1, "sysid": sysid, "seed": seed,
                     "params": msgspec.to_builtins(params), "dt_s": dt_s,
                     "config": msgspec.to_builtins(config)})

    def step(self, entry: dict[str, Any]) -> None:
        self._write({"type": "step", **entry})

    def event(self, entry: dict[str, Any]) -> None:
        self._write({"type": "event", **entry})

    def _write(self, obj: dict[str, Any]) -> None:
        if self._fh is None:
            return
        self._fh.write(json.dumps(obj, separators=(",", ":"), allow_nan=True) + "\n")
        self._fh.flush()

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


def step_entry(k: int, t_s: float, unix_s: float, own: tuple[float, float, float], state: Any, brightness: float,
               fresh: list[Any], result: Any, noise: Noise, sent: tuple[float, float, float] | None,
               compute_s: float, miss: bool) -> dict[str, Any]:
    """One step line: own state, the neighbours offered (and which were used), the draws, the setpoint."""
    return {
        "k": k, "t_s": t_s, "unix_s": unix_s,
        "own": {"north_m": own[0], "east_m": own[1], "down_m": own[2], "lat_deg": state.lat_deg,
                "lon_deg": state.lon_deg, "alt_amsl_m": state.alt_amsl_m, "relative_alt_m": state.relative_alt_m,
                "vn_mps": state.vn_mps, "ve_mps": state.ve_mps, "vd_mps": state.vd_mps, "mode": state.mode,
                "position_time_s": state.position_time_s},
        "sensor_value": state.sensor_value, "brightness": brightness,
        "neighbours": [{"sysid": n.sysid, "north_m": n.north_m, "east_m": n.east_m, "age_s": n.age_s, "seq": n.seq,
                        "used": bool(u)} for n, u in zip(fresh, result.used_mask)],
        "noise": {"speed": noise.speed[0].tolist(), "heading": noise.heading[0].tolist()},
        "displacement_m": result.displacement_ne_m.tolist(),
        "setpoint_ned_mps": list(sent or (0.0, 0.0, 0.0)),
        "compute_s": compute_s, "deadline_miss": miss,
    }


def read_record(path: str | Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """(header, step entries) of a flight record file."""
    header: dict[str, Any] | None = None
    steps: list[dict[str, Any]] = []
    with Path(path).open(encoding="utf-8") as fh:
        for line in fh:
            if not line.strip():
                continue
            obj = json.loads(line)
            if obj.get("type") == "header":
                header = obj
            elif obj.get("type") == "step":
                steps.append(obj)
    if header is None:
        raise ValueError(f"{path}: no header line (not a flight record)")
    return header, steps


def replay(path: str | Path, check_draws: bool = True) -> np.ndarray:
    """(K, 2) displacements recomputed from the record by the core rule, one row per step.

    With check_draws, also re-draws the noise from agent_rng(seed, sysid) and raises
    ValueError if the recorded draws differ (the record was not made by that seed).
    """
    header, steps = read_record(path)
    params = msgspec.convert(header["params"], RuleParams)
    rng = agent_rng(int(header["seed"]), int(header["sysid"]))
    out = np.zeros((len(steps), 2))
    for i, entry in enumerate(steps):
        noise = Noise(speed=np.array([entry["noise"]["speed"]], dtype=float),
                      heading=np.array([entry["noise"]["heading"]], dtype=float))
        if check_draws:
            expected = draw_noise(rng, 1)
            if not (np.array_equal(expected.speed, noise.speed) and np.array_equal(expected.heading, noise.heading)):
                raise ValueError(f"{path}: step {entry['k']}: recorded draws differ from agent_rng(seed, sysid)")
        own = np.array([entry["own"]["north_m"], entry["own"]["east_m"]], dtype=float)
        offered = entry["neighbours"]
        others = np.array([[n["north_m"], n["east_m"]] for n in offered], dtype=float).reshape(-1, 2)
        disp, _ = rule_displacement(own, float(entry["brightness"]), others, params, noise)
        out[i] = disp
    return out


def recorded_displacements(path: str | Path) -> np.ndarray:
    """(K, 2) displacements as recorded at flight time."""
    _, steps = read_record(path)
    return np.array([s["displacement_m"] for s in steps], dtype=float).reshape(-1, 2)
