"""CPU seconds and resident memory of the field test's children (psutil), with marks at moments of the run."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import psutil

from shiner_uav.field.procs import Child


class ResourceMonitor:
    """CPU seconds and resident memory of the children, sampled with psutil."""

    def __init__(self) -> None:
        self._procs: dict[int, tuple[str, psutil.Process]] = {}
        self.cpu_s: dict[int, float] = {}
        self.rss_peak_b: dict[int, int] = {}
        self.total_rss_peak_b = 0
        self.marks: dict[str, float] = {}

    def add(self, child: Child, kind: str) -> None:
        try:
            self._procs[child.pid] = (kind, psutil.Process(child.pid))
        except psutil.Error:
            pass

    def sample(self) -> None:
        total = 0
        for pid, (_, proc) in self._procs.items():
            try:
                with proc.oneshot():
                    t = proc.cpu_times()
                    rss = proc.memory_info().rss
            except psutil.Error:
                continue
            self.cpu_s[pid] = t.user + t.system
            self.rss_peak_b[pid] = max(self.rss_peak_b.get(pid, 0), rss)
            total += rss
        self.total_rss_peak_b = max(self.total_rss_peak_b, total)

    def cpu_by_kind(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for pid, (kind, _) in self._procs.items():
            out[kind] = out.get(kind, 0.0) + self.cpu_s.get(pid, 0.0)
        return out

    def mark(self, name: str) -> None:
        """Remember the total CPU seconds now (e.g. at the first and last step)."""
        self.sample()
        self.marks[name] = sum(self.cpu_s.values())
        self.marks[name + "_wall"] = time.monotonic()

    def report(self, vehicles: int) -> dict[str, Any]:
        by_kind = self.cpu_by_kind()
        total = sum(by_kind.values())
        out: dict[str, Any] = {
            "cpu_s_total": total,
            "cpu_s_agents": by_kind.get("agent", 0.0),
            "cpu_s_mocks": by_kind.get("mock", 0.0),
            "cpu_s_per_vehicle": total / max(1, vehicles),
            "rss_peak_mb_total": self.total_rss_peak_b / 2**20,
            "rss_peak_mb_per_agent": (np.mean([self.rss_peak_b[p] for p, (k, _) in self._procs.items()
                                               if k == "agent" and p in self.rss_peak_b]) / 2**20
                                      if any(k == "agent" for k, _ in self._procs.values()) else None),
        }
        if "swarm_start" in self.marks and "swarm_end" in self.marks:
            wall = self.marks["swarm_end_wall"] - self.marks["swarm_start_wall"]
            cpu = self.marks["swarm_end"] - self.marks["swarm_start"]
            out["swarming_cpu_cores"] = cpu / wall if wall > 0 else None
            out["swarming_cpu_cores_per_vehicle"] = cpu / wall / max(1, vehicles) if wall > 0 else None
        return out
