"""Fault injection: the TOML plan and its effect on the core."""

from __future__ import annotations

from pathlib import Path

import pymap3d
import pytest

from mock_vehicle.faults import FaultFile, FaultPlan, FaultSpec, Glitch, load_fault_plan
from shiner_uav.config import ConfigError
from tests.mock_vehicle.harness import ORIGIN, Harness


def faults(**kw) -> object:
    return FaultPlan(FaultFile(), FaultSpec(**kw), seed=1).for_vehicle(1)


def test_fault_file_merges_all_vehicle_and_flags(tmp_path: Path):
    path = tmp_path / "f.toml"
    path.write_text(
        "seed = 9\n[all]\nloss_rx = 0.1\nlatency_s = 0.05\n"
        "[vehicle.2]\nloss_rx = 0.3\ndie_at_s = 12.0\ngps_glitch = [{start_s = 1.0, end_s = 2.0, north_m = 5.0}]\n"
    )
    plan = load_fault_plan(path, FaultSpec(latency_s=0.2), seed=None)
    assert plan.seed == 9
    v1, v2 = plan.for_vehicle(1), plan.for_vehicle(2)
    assert (v1.loss_rx, v1.latency_s, v1.die_at_s) == (0.1, 0.2, None)
    assert (v2.loss_rx, v2.die_at_s) == (0.3, 12.0)
    assert v2.gps_offset_ne_m(1.5) == (5.0, 0.0) and v2.gps_offset_ne_m(2.5) == (0.0, 0.0)


@pytest.mark.parametrize("text, word", [
    ("[all]\nloss_rx = 2.0\n", "loss_rx"),
    ("[all]\noutages = [[5.0, 1.0]]\n", "outages"),
    ("[all]\nbogus = 1\n", "bogus"),
    ("[vehicle.x]\nloss_rx = 0.1\n", "vehicle"),
])
def test_bad_fault_files_name_the_key(tmp_path: Path, text: str, word: str):
    path = tmp_path / "f.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=word):
        load_fault_plan(path, FaultSpec(), seed=None)


def test_gps_loss_removes_fix_and_position_messages():
    h = Harness(faults=faults(gps_loss=[(1.0, 2.0)]))
    h.run(1.2)
    h.clear()
    h.run(0.6)
    assert h.messages("GLOBAL_POSITION_INT") == [] and h.messages("LOCAL_POSITION_NED") == []
    assert all(m.fix_type <= 1 for m in h.messages("GPS_RAW_INT"))
    assert h.command(400, 1) == 4  # PreArm: no fix
    h.run(0.5)
    h.clear()
    h.run(0.5)
    assert h.messages("GLOBAL_POSITION_INT") and h.messages("GPS_RAW_INT")[-1].fix_type == 3


def test_gps_glitch_jumps_the_reported_position_only():
    h = Harness(faults=faults(gps_glitch=[Glitch(start_s=1.0, end_s=2.0, north_m=30.0)]))
    h.run(1.5)
    gpi = h.messages("GLOBAL_POSITION_INT")[-1]
    n, e, _ = pymap3d.geodetic2ned(gpi.lat / 1e7, gpi.lon / 1e7, gpi.alt / 1000, ORIGIN.lat_deg, ORIGIN.lon_deg, ORIGIN.alt_m)
    assert n == pytest.approx(30.0, abs=0.05)
    assert h.ned()[0] == 0.0


def test_sensor_dropout_and_stuck_value():
    h = Harness(field=lambda n, e: n, faults=faults(sensor_dropout=[(1.0, 2.0)], sensor_stuck=[(2.5, 14.0)]))
    h.run(1.1)
    h.clear()
    h.run(0.8)
    assert h.messages("NAMED_VALUE_FLOAT") == []
    h.run(1.0)
    h.guided_takeoff()  # stuck at the value it had at t = 2.5 (on the ground at n = 0)
    h.run(2.0, every=lambda: h.velocity(3, 0, 0))
    assert h.ap.t_since_boot_s() < 14.0 and h.ned()[0] > 2.0
    assert h.messages("NAMED_VALUE_FLOAT")[-1].value == pytest.approx(0.0)
    h.run(14.5 - h.t, every=lambda: h.velocity(3, 0, 0))
    assert h.messages("NAMED_VALUE_FLOAT")[-1].value == pytest.approx(h.ned()[0], abs=1.0)


def test_extra_battery_drain():
    plain, drained = Harness(), Harness(faults=faults(battery_extra_a=50.0))
    plain.run(10.0)
    drained.run(10.0)
    assert drained.ap._used_mah - plain.ap._used_mah == pytest.approx(50.0 * 10 / 3.6, rel=0.02)


def test_vehicle_death_stops_output_and_it_falls():
    h = Harness(faults=faults(die_at_s=6.0))
    h.guided_takeoff()
    assert h.t < 6.0
    h.run_until(lambda: h.ap.dead, 10)
    assert "died" in h.events()
    h.clear()
    h.run(3.0)
    assert h.out == []
    assert h.alt_m() == pytest.approx(0.0, abs=0.01)
    assert h.command(400, 1) is None
