"""The scale benchmark's pieces: its motion model, its flags, and one tiny real run."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from shiner_uav.bus.scale_bench import build_parser, main, run_case, topology_configs
from shiner_uav.bus.scale_worker import Motion


def test_motion_is_deterministic_stays_on_its_square_and_bounces():
    a, b = Motion(50, 70.0, 2.0, seed=4), Motion(50, 70.0, 2.0, seed=4)
    for t in (0.0, 3.3, 100.0, 1234.5):
        pos = a.positions(t)
        assert np.array_equal(pos, b.positions(t))
        assert ((pos >= 0.0) & (pos <= 70.0)).all()
    step = np.hypot(*(a.positions(10.1) - a.positions(10.0)).T)
    assert (step <= 0.2 + 1e-9).all() and step.mean() > 0.1  # at most speed x dt, even on a bounce
    assert a.position(3, 5.0) == tuple(a.positions(5.0)[2])


@pytest.mark.parametrize("argv, needle", [
    (["--sizes", "1"], "--sizes 2..255"),
    (["--topologies", "mesh"], "mesh"),
    (["--cell-m", "5"], "must be >= the neighbour radius"),
    (["--window", "0"], "--window"),
])
def test_bad_flags_are_one_line_errors(argv, needle, capsys):
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own refusals
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_topology_configs(tmp_path):
    peers, router = topology_configs("peer", 3, tmp_path)
    assert router is None and "224.0.0.224:7446" not in peers[0].read_text().split("{", 1)[1]
    gossip, _ = topology_configs("gossip", 3, tmp_path)
    entry, other = (json.loads(g.read_text()) for g in gossip[:2])
    assert other["scouting"]["gossip"]["autoconnect"] == {"peer": []}
    assert other["connect"]["endpoints"] == entry["listen"]["endpoints"]
    clients, router = topology_configs("router", 2, tmp_path)
    assert router is not None and '"client"' in clients[0].read_text()


def test_a_tiny_run_through_a_router_hears_every_neighbour(tmp_path):
    args = build_parser().parse_args(["--processes", "2", "--window", "1.5", "--warmup", "1.0", "--radius", "20"])
    args.cell_m, args.margin, args.session_mode = 20.0, 1.5, "shared"
    flat = run_case(6, "router", "all", args, tmp_path)
    cells = run_case(6, "router", "cells", args, tmp_path)
    for case in (flat, cells):
        assert case["coverage_pct"] == 100.0 and case["on_time_pct"] > 90.0
        assert case["zenoh_sessions"] == 3 and case["processes"] == 2
    # all-to-all: every other agent at 5 Hz (the side is 10 sqrt(6) m, r = 20 m)
    assert math.isclose(flat["msgs_per_agent_s"], 25.0, rel_tol=0.25)
    assert cells["cells_per_agent"] >= 9
