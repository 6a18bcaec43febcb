"""Sim == flight: N live agents on an in-memory bus and a fake clock, seeded alike, trace the
same trajectories as the vectorised simulator (float tolerance)."""

from __future__ import annotations

import numpy as np

from shiner_uav.agent.record import FlightRecorder, recorded_displacements, replay
from shiner_uav.field_files import load_field
from shiner_uav.sim.simulator import per_agent_noise, simulate

from .conftest import base_config, run_async

SEED = 7
STEPS = 12


def _config(**rule):
    # limits wide open and no fence: the rule's displacement is flown as is
    return base_config(
        rule={"c1": 0.2, "c2_m": 1.0, "radius_m": 12.0, "weight": 20.0, "spacing_m": 3.0, "dt_s": 1.0, **rule},
        limits={"speed_max_mps": 200.0, "accel_max_mps2": 1000.0},
        fence={"kind": "none"},
        bus={"staleness_s": 3.0},
    )


def _fly(harness, cfg, starts, tmp_path=None):
    async def main():
        h = harness(cfg)
        field = load_field("cone")
        for i, start in enumerate(starts, start=1):
            layer_down = -cfg.layer.altitude_m(i)
            recorder = FlightRecorder(tmp_path, i) if tmp_path is not None else None
            h.add(i, start_ned=(start[0], start[1], layer_down), steps=STEPS, seed=SEED, armed=True, mode="GUIDED",
                  wait_swarm=len(starts), recorder=recorder,
                  brightness=lambda ne: float(field.brightness(np.asarray(ne, dtype=float))))
        codes = await h.run_until_done(80, tick_s=0.05)
        assert set(codes.values()) == {0}
        return h

    return run_async(main())


def test_live_agents_trace_the_simulator_trajectories(harness, tmp_path):
    cfg = _config()
    starts = np.array([[0.0, 0.0], [4.0, 1.0], [-2.0, 5.0], [6.0, -4.0], [30.0, 30.0]])
    h = _fly(harness, cfg, starts, tmp_path)
    sim = simulate(starts, load_field("cone"), cfg.rule.params(), STEPS, per_agent_noise(SEED, range(1, 6)))
    for i in range(1, 6):
        steps = h.of(i, "step")
        assert len(steps) == STEPS
        flown = np.array([[s["north_m"], s["east_m"]] for s in steps])
        np.testing.assert_allclose(flown, sim[:STEPS, i - 1], atol=1e-3)  # logged positions are rounded to mm
        # the exact positions: start of each step in the record plus its displacement
        disp = recorded_displacements(tmp_path / f"sysid-{i}.jsonl")
        np.testing.assert_allclose(sim[1:, i - 1] - sim[:-1, i - 1], disp, atol=1e-7)
    # the agents did interact (the far one never did)
    assert max(s["neighbours"] for s in h.of(1, "step")) >= 2
    assert max(s["neighbours"] for s in h.of(5, "step")) == 0
    # where each vehicle ended up after its last step: the simulator's last row
    for i in range(1, 6):
        link = h.links[i]
        last = [e for e in h.events[i] if e.get("phase") == "ending"][0]["t"]
        assert last > 0
        np.testing.assert_allclose(link.pos[:2], sim[STEPS, i - 1], atol=1e-6)


def test_replay_recomputes_every_step_from_the_record(harness, tmp_path):
    cfg = _config()
    starts = np.array([[0.0, 0.0], [3.0, 2.0], [-1.0, 4.0]])
    _fly(harness, cfg, starts, tmp_path)
    for i in range(1, 4):
        path = tmp_path / f"sysid-{i}.jsonl"
        np.testing.assert_allclose(replay(path), recorded_displacements(path), rtol=0, atol=1e-12)
