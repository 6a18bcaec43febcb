"""Run the orchestrator on a scenario with the stand-in processes: `python drive_stand_ins.py SCENARIO OUT PORT STEPS`.

The process's exit status is the field run's; used by the cleanup tests, which
interrupt or kill this process and look for orphans.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from conftest import stand_in_options  # noqa: E402

from shiner_uav.field.run import run_field  # noqa: E402
from shiner_uav.field.scenario import load_scenario  # noqa: E402

if __name__ == "__main__":
    scenario, out, port, steps = sys.argv[1], Path(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
    summary = run_field(load_scenario(scenario), stand_in_options(out, port, steps=steps))
    print(summary["exit_reason"], flush=True)
    sys.exit(summary["exit_code"])
