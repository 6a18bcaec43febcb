"""No orphans, ever: children are stopped on a death, on Ctrl-C, and die with a SIGKILLed orchestrator."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from shiner_uav.field.procs import Supervisor
from shiner_uav.field.run import run_field
from shiner_uav.field.scenario import load_scenario

from .conftest import HERE, stand_in_options

DRIVER = HERE / "drive_stand_ins.py"


def _alive(pids: set[int]) -> list[int]:
    out = []
    for pid in pids:
        try:
            if psutil.Process(pid).status() != psutil.STATUS_ZOMBIE:
                out.append(pid)
        except psutil.NoSuchProcess:
            pass
    return out


def _wait_gone(pids: set[int], timeout_s: float = 5.0) -> list[int]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and _alive(pids):
        time.sleep(0.05)
    return _alive(pids)


def _start_driver(scenario: Path, out: Path, port: int, steps: int, env: dict[str, str] | None = None) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(DRIVER), str(scenario), str(out), str(port), str(steps)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, **(env or {})})


def _children_once_swarming(driver: subprocess.Popen, out: Path, vehicles: int, timeout_s: float = 20.0) -> set[int]:
    """The driver's descendants, once every agent has logged a step."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        logs = [out / "agents" / str(i) / "agent.log" for i in range(1, vehicles + 1)]
        if all(p.is_file() and '"step"' in p.read_text() for p in logs):
            kids = {p.pid for p in psutil.Process(driver.pid).children(recursive=True)}
            assert len(kids) >= vehicles + 1
            return kids
        assert driver.poll() is None, driver.communicate()
        time.sleep(0.05)
    raise AssertionError("the stand-in swarm never started stepping")


def test_stand_in_run_is_clean_and_complete(tiny_scenario: Path, tmp_path: Path) -> None:
    summary = run_field(load_scenario(tiny_scenario), stand_in_options(tmp_path / "out", 0))
    assert summary["exit_code"] == 0, summary["exit_reason"]
    # the operator's land goes out once every agent reported step T - 1; stepping every 0.2 s, a
    # stand-in may fly a step or two more before it arrives on a loaded machine (never fewer)
    assert summary["landed"] == 4 and 40 <= summary["steps_reported"] <= 4 * 13
    for name in ("summary.json", "report.md", "snapshots.png", "convergence.png", "tracks.png", "agent.toml"):
        assert (tmp_path / "out" / name).is_file(), name
    assert 10 <= (tmp_path / "out" / "agents" / "3" / "agent.log").read_text().count('"step"') <= 13


def test_agent_death_fails_the_run_but_the_others_fly_on_and_nothing_is_left(tiny_scenario: Path,
                                                                             tmp_path: Path) -> None:
    # degrade, never collapse: the dead agent's vehicle is landed by the ground station, the others finish
    out = tmp_path / "out"
    driver = _start_driver(tiny_scenario, out, 0, 40, env={"STAND_IN_DIE": "2:5"})
    kids = _children_once_swarming(driver, out, 4)
    stdout, _ = driver.communicate(timeout=60)
    assert driver.returncode == 1
    assert "agent 2 exited with status 1 (stand-in told to die)" in stdout
    assert _wait_gone(kids) == []
    summary = json.loads((out / "summary.json").read_text())
    assert summary["first_failure"]["sysid"] == 2 and summary["first_failure"]["what"] == "agent exit"
    steps = {i: a["steps"] for i, a in summary["agents"].items()}
    # the operator lands the others once each reported its 40th step (the stand-ins are not on one step
    # grid as the agents are: one may step once or twice more before the land reaches it)
    assert steps["2"] == 5 and all(40 <= steps[i] <= 43 for i in "134"), steps
    assert summary["gcs_landed"] == [2] and summary["landed"] == 4


def test_ctrl_c_stops_every_process(tiny_scenario: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    driver = _start_driver(tiny_scenario, out, 0, 500)
    kids = _children_once_swarming(driver, out, 4)
    driver.send_signal(signal.SIGINT)
    stdout, _ = driver.communicate(timeout=30)
    assert driver.returncode == 130
    assert "interrupted" in stdout
    assert _wait_gone(kids) == []
    assert (out / "summary.json").is_file()


def test_second_ctrl_c_kills_agents_that_ignore_sigterm(tiny_scenario: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    driver = _start_driver(tiny_scenario, out, 0, 500, env={"STAND_IN_HANG": "1"})
    kids = _children_once_swarming(driver, out, 4)
    driver.send_signal(signal.SIGINT)
    time.sleep(1.0)
    assert driver.poll() is None  # still waiting for the agents to land
    driver.send_signal(signal.SIGINT)
    driver.communicate(timeout=20)
    assert driver.returncode == 130
    assert _wait_gone(kids) == []


def test_sigkilled_orchestrator_takes_its_children_along(tiny_scenario: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    driver = _start_driver(tiny_scenario, out, 0, 500)
    kids = _children_once_swarming(driver, out, 4)
    driver.kill()
    driver.communicate(timeout=10)
    assert _wait_gone(kids) == []


def test_stop_escalates_to_sigkill_and_reaches_grandchildren() -> None:
    code = ("import signal, subprocess, sys, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); "
            "p = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)']); "
            "print(p.pid, flush=True); time.sleep(60)")

    async def main() -> tuple[int, int, float]:
        sup = Supervisor(grace_s=0.5)
        lines: list[str] = []
        child = await sup.spawn("stubborn", [sys.executable, "-c", code], on_line=lines.append)
        while not lines:
            await asyncio.sleep(0.02)
        t0 = time.monotonic()
        rc = await sup.stop(child)
        sup.close()
        return rc, int(lines[0]), time.monotonic() - t0

    rc, grandchild, took = asyncio.run(main())
    assert rc == -signal.SIGKILL
    assert 0.4 < took < 3.0
    assert _wait_gone({grandchild}) == []


def test_kill_all_now_at_exit_leaves_nothing() -> None:
    async def main() -> set[int]:
        sup = Supervisor()
        kids = [await sup.spawn(f"c{i}", [sys.executable, "-c", "import time; time.sleep(60)"]) for i in range(3)]
        await asyncio.sleep(0.2)
        sup.kill_all_now()
        for c in kids:
            await sup.wait(c)
        sup.close()
        return {c.pid for c in kids}

    assert _wait_gone(asyncio.run(main())) == []


@pytest.fixture(autouse=True)
def _no_leftovers() -> None:
    before = {p.pid for p in psutil.Process().children(recursive=True)}
    yield
    after = {p.pid for p in psutil.Process().children(recursive=True)} - before
    assert _wait_gone(after) == []


def test_killed_agent_is_an_expected_fault_and_its_vehicle_is_landed_by_the_gcs(tiny_scenario: Path,
                                                                                tmp_path: Path) -> None:
    text = tiny_scenario.read_text().replace("grace_s = 3.0", "grace_s = 3.0\ngcs_land_after_s = 0.5") + (
        '\n[[faults.inject]]\naction = "agent_kill"\nsysid = 2\nat_step = 3\n'
        '\n[[expect]]\nwhat = "gcs_landed"\nsysid = 2\n')
    tiny_scenario.write_text(text)
    summary = run_field(load_scenario(tiny_scenario), stand_in_options(tmp_path / "out", 0))
    assert summary["exit_code"] == 0, summary["exit_reason"]
    assert summary["killed_agents"] == [2] and summary["gcs_landed"] == [2]
    assert summary["landed"] == 4
    assert summary["agents"]["2"]["exit_code"] == -signal.SIGKILL
    assert any("SIGKILLed agent 2" in n for n in summary["notes"])
    assert summary["injections"][0]["action"] == "agent_kill" and summary["injections"][0]["step"] >= 3
    assert summary["verdict"]["expected"]["ok"] and summary["verdict"]["records"]["ok"]


def test_children_can_be_started_nicer_than_the_orchestrator() -> None:
    async def main() -> int:
        sup = Supervisor()
        lines: list[str] = []
        child = await sup.spawn("nice", [sys.executable, "-c", "import os; print(os.nice(0))"], on_line=lines.append,
                                nice=7)
        await sup.wait(child)
        sup.close()
        return int(lines[0])

    assert asyncio.run(main()) == os.nice(0) + 7


def test_router_mode_starts_a_zenoh_router_and_stops_it(tiny_scenario: Path, tmp_path: Path) -> None:
    import dataclasses

    opts = dataclasses.replace(stand_in_options(tmp_path / "out", 0), zenoh="router")
    summary = run_field(load_scenario(tiny_scenario), opts)
    assert summary["exit_code"] == 0, summary["exit_reason"]
    assert (tmp_path / "out" / "zenoh-router.log").read_text().startswith("zenoh router: ready")
    assert '"client"' in (tmp_path / "out" / "zenoh-client.json5").read_text()
    assert summary["mock_processes"] == 1
