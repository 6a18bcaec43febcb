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
    """The quick scenario cut down to 4 vehicles, 10 steps of 0.2 s (a path)."""
    text = (config_dir() / "field" / "quick.toml").read_text()
    text = text.replace("steps = 12", "steps = 10").replace("dt_s = 1.5", "dt_s = 0.2").replace("vehicles = 6", "vehicles = 4")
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
