"""Local sensor readers, and the flight record's content."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

from shiner_uav.agent.config import SensorConfig
from shiner_uav.agent.record import FlightRecorder, read_record, replay
from shiner_uav.agent.sensor import LocalSensor, parse_number
from shiner_uav.clock import FakeClock

from .conftest import base_config, run_async


def test_parse_number_takes_the_first_finite_number():
    assert parse_number("lux=12.5 ok") == 12.5
    assert parse_number("  -3e2\n") == -300.0
    assert parse_number("nan") is None and parse_number("no digits") is None


def test_file_sensor_reads_the_latest_value_and_counts_failures(tmp_path):
    path = tmp_path / "light"
    path.write_text("42.0\n")
    clock = FakeClock(5.0)
    sensor = LocalSensor(SensorConfig(source="file", path=str(path)), clock)

    async def main():
        assert await sensor.read_once() == 42.0
        assert sensor.value == 42.0 and sensor.time_s == 5.0
        path.write_text("garbage")
        assert await sensor.read_once() is None
        path.unlink()
        assert await sensor.read_once() is None

    run_async(main())
    assert sensor.value == 42.0 and sensor.counters == {"reads": 1, "failures": 2}


def test_command_sensor_runs_the_command_with_a_timeout():
    clock = FakeClock()
    ok = LocalSensor(SensorConfig(source="command", command_timeout_s=20.0,  # generous: a loaded CI machine
                                  command=[sys.executable, "-c", "print('7.25 lux')"]), clock)
    slow = LocalSensor(SensorConfig(source="command", command_timeout_s=0.2,
                                    command=[sys.executable, "-c", "import time; time.sleep(30)"]), clock)

    async def main():
        assert await ok.read_once() == 7.25
        assert await slow.read_once() is None

    run_async(main())
    assert slow.counters["failures"] == 1


def test_agent_flies_on_a_local_file_sensor(harness, tmp_path):
    path = tmp_path / "light"
    path.write_text("3.0")
    cfg = base_config(sensor={"source": "file", "path": str(path), "gain": 2.0, "offset": 1.0})

    async def main():
        h = harness(cfg)
        runner = h.add(1, steps=3)
        runner.local_sensor = LocalSensor(cfg.sensor, h.clock)
        h.links[1].sensor_frozen = True  # the MAVLink sensor is dead: only the file feeds the rule
        codes = await h.run_until_done(60)
        assert codes == {1: 0}
        assert [s["brightness"] for s in h.of(1, "step")] == [7.0, 7.0, 7.0]

    run_async(main())


def test_record_holds_everything_a_step_used(harness, tmp_path):
    async def main():
        h = harness()
        h.add(1, steps=4, recorder=FlightRecorder(tmp_path, 1))
        h.add(2, steps=4, start_ned=(3.0, 0.0, 0.0))
        assert (await h.run_until_done(60))[1] == 0

    run_async(main())
    header, steps = read_record(tmp_path / "sysid-1.jsonl")
    assert header["sysid"] == 1 and header["seed"] == 1 and header["params"]["c1"] == 0.05
    assert [s["k"] for s in steps] == [0, 1, 2, 3]
    for s in steps:
        assert set(s) >= {"t_s", "unix_s", "own", "brightness", "neighbours", "noise", "displacement_m",
                          "setpoint_ned_mps"}
        assert s["neighbours"] and s["neighbours"][0]["sysid"] == 2 and "age_s" in s["neighbours"][0]
    np.testing.assert_allclose(replay(tmp_path / "sysid-1.jsonl"), [s["displacement_m"] for s in steps])
    lines = (tmp_path / "sysid-1.jsonl").read_text().splitlines()
    assert any(json.loads(line).get("event") == "exit" for line in lines)


def test_replay_rejects_a_record_of_another_seed(harness, tmp_path):
    async def main():
        h = harness()
        h.add(1, steps=2, recorder=FlightRecorder(tmp_path, 1))
        await h.run_until_done(60)

    run_async(main())
    path = tmp_path / "sysid-1.jsonl"
    text = path.read_text().replace('"seed":1,', '"seed":2,', 1)
    path.write_text(text)
    with pytest.raises(ValueError, match="draws differ"):
        replay(path)
