"""`shiner-uav field` flags: bad ones are one-line errors with exit status 2, before anything starts."""

from __future__ import annotations

from pathlib import Path

import pytest

from shiner_uav.cli import main
from shiner_uav.field.bench import row, table
from shiner_uav.field.progress import plain_line, snapshot
from shiner_uav.field.records import FieldState


@pytest.mark.parametrize("argv, needle", [
    (["--scenario", "no-such"], "unknown field 'no-such'"),
    (["--vehicles", "0"], "--vehicles must be >= 1"),
    (["--steps", "-3"], "--steps must be >= 1"),
    (["--mock-processes", "0"], "--mock-processes"),
    (["--base-port", "80"], "--base-port"),
    (["--scenario", "faults", "--vehicles", "4"], "faults name a vehicle"),
    (["--scenario", "quick", "--vehicles", "5000"], "do not fit"),
    (["--tls"], "--tls needs --secure"),
    (["--secure", "--tls", "--zenoh", "router"], "not with a Zenoh router"),
    (["--scenario", "faults/zenoh-router", "--secure", "--tls"], "not with a Zenoh router"),
])
def test_bad_flags_are_one_line_errors(argv: list[str], needle: str, capsys: pytest.CaptureFixture[str],
                                       tmp_path: Path) -> None:
    assert main(["field", "--out", str(tmp_path / "o"), *argv]) == 2
    err = capsys.readouterr().err
    assert needle in err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_argparse_errors_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["field", "--autopilot", "betaflight"])
    assert exc.value.code == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_bad_scenario_file_is_a_one_line_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("vehicles = 'many'\n")
    assert main(["field", "--scenario", str(bad)]) == 2
    assert "vehicles" in capsys.readouterr().err


def test_progress_line_shows_the_figures() -> None:
    state = FieldState(sysids=[1, 2], steps=10)
    state.agent_line(1, '{"t": 1, "sysid": 1, "event": "step", "k": 3, "steps": 10, "north_m": 3.0, "east_m": 4.0,'
                        ' "brightness": 5.0, "neighbours": 1, "neighbour_age_s": [0.1], "compute_s": 0.001,'
                        ' "deadline_miss": false}')
    state.mock_line('{"time_s": 1.0, "unix_s": 2.0, "sysid": 2, "event": "arm"}')
    s = snapshot(state, __import__("numpy").zeros(2))
    assert s["step"] == 3 and s["median_distance_m"] == 5.0 and s["airborne"] == 1
    line = plain_line(s)
    assert "step 3/10" in line and "median distance 5.0 m" in line and "airborne 1/2" in line


def test_bench_table_has_a_row_per_run() -> None:
    summary = {"vehicles": 10, "exit_code": 0, "timings_s": {"wall_s": 60.0}, "swarm_wall_s": 80.5,
               "real_time_s": 80.0, "resources": {"cpu_s_total": 50.0, "cpu_s_per_vehicle": 5.0,
                                                  "swarming_cpu_cores": 0.3, "swarming_cpu_cores_per_vehicle": 0.03,
                                                  "rss_peak_mb_total": 900.0, "rss_peak_mb_per_agent": 85.0},
               "step_deadline_misses": 1, "steps_reported": 200, "guided_timeouts": 0,
               "neighbour_age_s": {"p50": 0.05, "p99": 0.2}, "landed": 10, "exit_reason": "ok"}
    text = table([row(summary)])
    assert text.count("\n") == 2
    assert "| 10 | 0 | 60 | 80.5/80 |" in text and "1/200 (0.50%)" in text and "50/200" in text
