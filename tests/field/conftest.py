"""Shared helpers of the field tests: a tiny scenario and orchestrator options with stand-in processes."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from shiner_uav.config import config_dir
from shiner_uav.field.hooks import all_hooks
from shiner_uav.field.orchestrator import FieldOptions

HERE = Path(__file__).resolve().parent
STAND_INS = HERE / "stand_ins.py"


@pytest.fixture
def tiny_scenario(tmp_path: Path) -> Path:
    """The quick scenario cut down to 4 vehicles, 10 steps of 0.2 s, judged as the stand-ins fly (a path)."""
    text = (config_dir() / "field" / "quick.toml").read_text()
    for old, new in (("steps = 12", "steps = 10"), ("dt_s = 1.5", "dt_s = 0.2"), ("vehicles = 6", "vehicles = 4"),
                     ('convergence = "envelope"', 'convergence = "margin"'), ("envelope_seeds = 400", "envelope_seeds = 0"),
                     ("neighbours_mean_min = 3.5", "neighbours_mean_min = 1.5")):
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / "tiny.toml"
    path.write_text(text)
    return path


def stand_in_options(out: Path, base_port: int, vehicles: int = 4, steps: int = 10) -> FieldOptions:
    """FieldOptions running the stand-in mock and agents instead of the real programs."""
    return FieldOptions(
        out=out, vehicles=vehicles, steps=steps, seed=1, autopilot="ardupilot", backend="pymavlink",
        base_port=base_port, progress="off",
        mock_cmd=[sys.executable, str(STAND_INS), "mock"], agent_cmd=[sys.executable, str(STAND_INS), "agent"],
        hooks=all_hooks(),
    )
