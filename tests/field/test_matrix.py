"""The fault matrix's rows: PASS, FAIL and AWAITS from (fake) runs, and its files; the CLI's checks of --matrix."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from shiner_uav.cli import main
from shiner_uav.field.hooks import Hooks, all_hooks
from shiner_uav.field.matrix import matrix_scenarios, row_of, run_matrix
from shiner_uav.field.plan import CHECKS
from shiner_uav.field.scenario import load_scenario


def fake_summary(failing: dict[str, str] | None = None, landed: int = 4) -> dict:
    failing = failing or {}
    verdict = {c: {"ok": c not in failing, "value": 0, "threshold": 0, "detail": failing.get(c, "fine")} for c in CHECKS}
    return {"verdict": verdict, "landed": landed, "vehicles": 4, "exit_code": 1 if failing else 0,
            "first_failure": None, "out": "x"}


def test_a_row_passes_when_the_verdict_is_what_must_happen() -> None:
    sc = load_scenario("faults/agent-kill")
    row = row_of(sc, fake_summary(), [], 50.0)
    assert (row["result"], row["landed"], row["records_complete"], row["outcome"]) == ("PASS", "4/4", True,
                                                                                     "all checks passed")
    assert row["expected"] == sc.spec.must_happen and row["fault"] == sc.spec.description
    row = row_of(sc, fake_summary({"records": "vehicle 2: record misses step(s) 4"}), [], 50.0)
    assert row["result"] == "FAIL" and row["records_complete"] is False and "records FAILED" in row["outcome"]


def test_the_dead_bus_row_passes_only_when_the_neighbours_check_fails() -> None:
    sc = load_scenario("faults/zenoh-dead")
    assert row_of(sc, fake_summary({"neighbours": "0.00 neighbours"}), [], 1.0)["result"] == "PASS"
    assert row_of(sc, fake_summary({"neighbours": "0.00", "converged": "21 m"}), [], 1.0)["result"] == "PASS"
    assert row_of(sc, fake_summary({"neighbours": "0.00", "expected": "x"}), [], 1.0)["result"] == "FAIL"
    assert row_of(sc, fake_summary({"neighbours": "0.00", "landed": "3/4"}), [], 1.0)["result"] == "FAIL"


def test_rows_that_need_a_missing_hook_await_it_and_the_files_say_so(tmp_path: Path) -> None:
    flown: list[str] = []

    def fly(sc, out: Path) -> dict:  # type: ignore[no-untyped-def]
        flown.append(sc.name)
        return fake_summary()

    rows = run_matrix(tmp_path, fly, Hooks(mock_fault_keys=frozenset({"outages"})),
                      only=["link-cut", "zenoh-dead", "agent-kill"])
    assert [r["result"] for r in rows] == ["PASS", "AWAITS", "PASS"]
    assert flown == ["faults/link-cut", "faults/agent-kill"]
    assert rows[1]["awaits"] == ["agent flag --fault-bus-rx-loss"]
    data = json.loads((tmp_path / "matrix.json").read_text())
    assert [r["scenario"] for r in data["rows"]] == ["faults/link-cut", "faults/zenoh-dead", "faults/agent-kill"]
    md = (tmp_path / "matrix.md").read_text()
    assert "2 of 3 rows pass" in md and "| fault | vehicles | landed | records complete | outcome | expected |" in md
    assert "**AWAITS**" in md and "not run: awaits agent flag --fault-bus-rx-loss" in md


def test_the_matrix_has_a_row_per_fault_of_the_issue() -> None:
    names = {sc.name.split("/")[1] for sc in matrix_scenarios()}
    assert names == {"mavlink-loss-30", "zenoh-loss-50", "link-cut", "autopilot-reboot", "gps-loss", "gps-glitch",
                     "sensor-stuck", "sensor-nan", "sensor-absent", "agent-kill", "zenoh-router", "clock-offset",
                     "battery-low", "pilot-mode", "zenoh-dead"}
    with pytest.raises(ValueError, match="unknown matrix row"):
        matrix_scenarios(["no-such-fault"])
    assert [sc.name for sc in matrix_scenarios(["agent-kill", "link-cut"])] == ["faults/agent-kill", "faults/link-cut"]
    assert all(row_of(sc, None, ["x"], 0)["result"] == "AWAITS" for sc in matrix_scenarios(["gps-loss"]))
    assert all_hooks().boot_scale


@pytest.mark.parametrize("argv, needle", [
    (["--matrix", "--vehicles", "3"], "--vehicles"),
    (["--matrix", "--only", "nope"], "unknown matrix row"),
    (["--only", "link-cut"], "--only needs --matrix"),
    (["--scenario", "faults/zenoh-router", "--zenoh", "peer"], "--zenoh peer"),
])
def test_bad_matrix_flags_are_one_line_errors(argv: list[str], needle: str, capsys: pytest.CaptureFixture[str],
                                              tmp_path: Path) -> None:
    assert main(["field", "--out", str(tmp_path / "o"), *argv]) == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1
