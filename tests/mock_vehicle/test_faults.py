"""Fault injection: the TOML plan and its effect on the core."""

from __future__ import annotations

import math
from pathlib import Path

import pymap3d
import pytest

from mock_vehicle.faults import FaultFile, FaultPlan, FaultSpec, Glitch, load_fault_plan
from shiner_uav.config import ConfigError
from tests.mock_vehicle.harness import NAN, ORIGIN, Harness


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


def until(h: Harness, t_s: float) -> None:
    """Advance the fake clock to t_s (s since start)."""
    h.run(t_s - h.t)


def test_gps_loss_drops_the_fix_keeps_stale_position_and_loses_the_ekf_position():
    h = Harness(faults=faults(gps_loss=[(2.0, 10.0)]))
    h.stream()
    until(h, 1.9)
    good = h.messages("GLOBAL_POSITION_INT")[-1]
    assert h.messages("EKF_STATUS_REPORT")[-1].flags == 0x033F
    h.clear()
    until(h, 3.0)
    assert all(m.fix_type <= 1 and m.satellites_visible == 0 for m in h.messages("GPS_RAW_INT"))
    stale = h.messages("GLOBAL_POSITION_INT")
    assert len(stale) >= 4  # still sent, with the last position (GCS_Common: "we send stale data")
    assert all((m.lat, m.lon) == (good.lat, good.lon) for m in stale)
    flags = h.messages("EKF_STATUS_REPORT")[-1].flags
    assert not flags & 0x10 and flags & 0x08  # absolute position lost, dead reckoning
    assert h.command(176, 1, 4) == 0  # GUIDED may be selected disarmed, but not armed in
    assert h.command(400, 1) == 4 and "Arm: GPS 1: Bad fix" in h.texts()
    until(h, 7.5)
    assert h.messages("EKF_STATUS_REPORT")[-1].flags == 0x00A7  # constant position mode after 5 s
    assert "EKF3 IMU0 stopped aiding" in h.texts()
    until(h, 12.0)
    assert h.messages("GPS_RAW_INT")[-1].fix_type == 3
    assert h.messages("EKF_STATUS_REPORT")[-1].flags == 0x033F
    assert "EKF3 IMU0 is using GPS" in h.texts()  # again after the loss


def test_gps_loss_in_flight_triggers_the_ekf_failsafe_and_lands():
    h = Harness(faults=faults(gps_loss=[(6.0, 60.0)]))
    h.guided_takeoff()
    assert h.t < 6.0
    h.run(6.0 - h.t + 4.9, every=lambda: h.velocity(1.0, 0, 0))
    assert h.ap.mode_name == "GUIDED"  # dead reckoning for 5 s
    h.run(1.5, every=lambda: h.velocity(1.0, 0, 0))
    assert h.ap.mode_name == "LAND" and "ekf_failsafe" in h.events()
    assert "EKF variance" in h.texts()
    assert h.run_until(lambda: not h.ap.armed, 40)


def test_gps_glitch_jumps_the_reported_position_only():
    h = Harness(faults=faults(gps_glitch=[Glitch(start_s=1.0, end_s=2.0, north_m=30.0)]))
    h.stream()
    until(h, 1.5)
    gpi = h.messages("GLOBAL_POSITION_INT")[-1]
    n, e, _ = pymap3d.geodetic2ned(gpi.lat / 1e7, gpi.lon / 1e7, gpi.alt / 1000, ORIGIN.lat_deg, ORIGIN.lon_deg, ORIGIN.alt_m)
    assert n == pytest.approx(30.0, abs=0.05)
    assert h.ned()[0] == 0.0
    assert h.messages("EKF_STATUS_REPORT")[-1].flags & 0x8000  # EKF_GPS_GLITCHING


def test_sensor_dropout_stuck_value_and_nan():
    h = Harness(field=lambda n, e: n, faults=faults(sensor_dropout=[(1.0, 2.0)], sensor_stuck=[(2.5, 14.0)],
                                                     sensor_nan=[(16.0, 17.0)]))
    until(h, 1.1)
    h.clear()
    until(h, 1.9)
    assert h.messages("NAMED_VALUE_FLOAT") == []
    until(h, 2.9)
    h.guided_takeoff()  # stuck at the value it had at t = 2.5 (on the ground at n = 0)
    h.run(2.0, every=lambda: h.velocity(3, 0, 0))
    assert h.ap.t_faults_s() < 14.0 and h.ned()[0] > 2.0
    assert h.messages("NAMED_VALUE_FLOAT")[-1].value == pytest.approx(0.0)
    until(h, 14.5)
    assert h.messages("NAMED_VALUE_FLOAT")[-1].value == pytest.approx(h.ned()[0], abs=1.0)
    until(h, 16.5)
    assert math.isnan(h.messages("NAMED_VALUE_FLOAT")[-1].value)
    assert "sensor_nan" in [e.data.get("kind") for e in h.ap.events if e.event == "fault_start"]
    until(h, 17.5)
    assert math.isfinite(h.messages("NAMED_VALUE_FLOAT")[-1].value)


def test_extra_battery_drain():
    plain, drained = Harness(), Harness(faults=faults(battery_extra_a=50.0))
    before = plain.ap.battery.used_mah, drained.ap.battery.used_mah
    plain.run(10.0)
    drained.run(10.0)
    used = plain.ap.battery.used_mah - before[0], drained.ap.battery.used_mah - before[1]
    assert used[1] - used[0] == pytest.approx(50.0 * 10 / 3.6, rel=0.02)


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_reboot_mid_flight_falls_silent_then_boots_disarmed_without_home(flavour):
    h = Harness(flavour=flavour, faults=faults(reboot_at_s=8.0), params={"MPC_TKO_SPEED": 3.0} if flavour == "px4" else None)
    if flavour == "px4":
        assert h.command(400, 1) == 0
        assert h.command(22, NAN, NAN, NAN, NAN, NAN, NAN, NAN) == 0
        assert h.run_until(lambda: h.alt_m() > 2.0, 10)
    else:
        h.guided_takeoff()
    boot_mode = h.ap.flavour.initial_mode
    until(h, 8.05)
    assert not h.ap.armed and "reboot" in h.events()
    h.clear()
    assert h.command(400, 1) is None  # silent: nothing answers
    until(h, 10.9)
    assert h.out == [] and h.alt_m() < 0.05  # motors off: it fell
    until(h, 11.1)  # back: HEARTBEAT again, in its boot mode, the timeline from zero
    hb = h.messages("HEARTBEAT")[-1]
    assert hb.custom_mode == boot_mode and not hb.base_mode & 128
    assert h.ap.home_ned is None and h.ap.t_boot_s < 0.3 and "boot" in h.events()
    assert h.run_until(lambda: h.ap.estimator.using_gps and h.ap.home_ned is not None, 5)


def test_fault_file_has_reboot_and_sensor_nan(tmp_path: Path):
    path = tmp_path / "f.toml"
    path.write_text("[vehicle.3]\nreboot_at_s = 40.0\nsensor_nan = [[5.0, 6.0]]\n")
    v3 = load_fault_plan(path, FaultSpec(), seed=None).for_vehicle(3)
    assert v3.reboot_at_s == 40.0 and v3.sensor_nan(5.5) and not v3.sensor_nan(6.5)
    path.write_text("[all]\nreboot_at_s = -1.0\n")
    with pytest.raises(ConfigError, match="reboot_at_s"):
        load_fault_plan(path, FaultSpec(), seed=None)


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
