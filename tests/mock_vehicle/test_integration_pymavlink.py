"""mock-vehicle as a real process over real UDP, driven by a pymavlink ground station."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from tests.mock_vehicle.gcs import Gcs
from tests.mock_vehicle.proc import FAST, MockProcess, mock_vehicle

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
CLIMB = ["--param", "PILOT_SPEED_UP=500", "--param", "WPNAV_SPEED_UP=500", "--param", "WPNAV_SPEED_DN=500", "--param", "LAND_SPEED=200", "--param", "LAND_ALT_LOW=200"]
GUID_TIMEOUT_S = 1.5


def fly_ardupilot(g: Gcs, ready_timeout_s: float = 10.0) -> dict[str, float]:
    """Wait for the EKF, GUIDED, arm, take off to 10 m, 3 s north at 3 m/s, stop, land; returns measurements."""
    g.heartbeat()
    assert g.wait(lambda: "HEARTBEAT" in g.latest, 5, every=g.heartbeat)
    hb = g.latest["HEARTBEAT"]
    assert (hb.type, hb.autopilot) == (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)
    g.wait(lambda: False, 1.0)
    assert set(g.latest) <= {"HEARTBEAT", "STATUSTEXT", "NAMED_VALUE_FLOAT"}  # only the sensor script talks unasked
    g.request_streams()
    assert g.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4) == ACCEPTED
    first_try = g.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    refused_before_ready = first_try == mavlink.MAV_RESULT_FAILED and not g.ekf_uses_gps()
    assert g.wait(g.ekf_uses_gps, ready_timeout_s, every=g.heartbeat, period_s=0.5)
    t_ready = time.monotonic()
    assert g.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    assert g.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == ACCEPTED
    assert g.wait(lambda: g.rel_alt_m() > 9.8, 10, every=g.heartbeat, period_s=0.5)
    n0 = g.local()[0]
    t0 = time.monotonic()
    g.wait(lambda: time.monotonic() - t0 >= 3.0, 4, every=lambda: g.velocity(3.0, 0, 0))
    g.wait(lambda: False, 0.15)
    moved_n = g.local()[0] - n0
    moved_e = g.local()[1]
    t_stop = time.monotonic()
    fast_until = t_stop
    while time.monotonic() - t_stop < GUID_TIMEOUT_S + 3.0:
        g.wait(lambda: False, 0.05)
        if g.speed_mps() > 2.5:
            fast_until = time.monotonic()
        if g.speed_mps() < 0.1:
            break
    stopped_after = time.monotonic() - t_stop
    assert g.command(mavlink.MAV_CMD_NAV_LAND) == ACCEPTED
    assert g.wait(lambda: not g.armed(), 15, every=g.heartbeat, period_s=0.5)
    return {"moved_n": moved_n, "moved_e": moved_e, "stopped_after": stopped_after, "fast_for": fast_until - t_stop,
            "alt": g.rel_alt_m(), "refused_before_ready": refused_before_ready, "t_ready": t_ready}


def test_pymavlink_flight_over_udp_from_a_realistic_cold_boot(tmp_path: Path):
    """The real ArduCopter timeline (MOCK_BOOT_SCALE 1): arming is refused until the EKF uses GPS at ~40 s."""
    events = tmp_path / "events.jsonl"
    t_start = time.monotonic()
    with mock_vehicle("--mavlink", "udpin:127.0.0.1:15500", *CLIMB, "--param", f"GUID_TIMEOUT={GUID_TIMEOUT_S}",
                      "--events", str(events), "--record", str(tmp_path / "truth.csv"), "--quiet") as proc:
        g = Gcs(15500)
        try:
            result = fly_ardupilot(g, ready_timeout_s=80.0)
            texts = list(g.texts)
        finally:
            g.close()
        assert proc.stop() == 0
    assert result["refused_before_ready"]
    assert "Arm: Need Position Estimate" in texts and "EKF3 IMU0 is using GPS" in texts
    assert result["t_ready"] - t_start > 35.0  # judged on the wall clock: never earlier than the real one
    assert 6.5 < result["moved_n"] < 10.5 and abs(result["moved_e"]) < 0.2
    assert abs(result["alt"]) < 0.1
    events = [json.loads(line) for line in events.read_text().splitlines()]
    names = [e["event"] for e in events]
    for name in ("mode_change", "arm", "takeoff", "guided_timeout", "land", "disarm"):
        assert name in names
    # judged on the mock's own clock, so a loaded machine does not change the verdict:
    # the velocity target is dropped GUID_TIMEOUT after the last setpoint ...
    timeout_ev = [e for e in events if e["event"] == "guided_timeout"][0]
    assert GUID_TIMEOUT_S <= timeout_ev["age_s"] < GUID_TIMEOUT_S + 0.3
    rows = [r for r in csv.DictReader((tmp_path / "truth.csv").open())]
    speed = [(float(r["time_s"]), math.hypot(float(r["vn_mps"]), float(r["ve_mps"]))) for r in rows]
    t_out = timeout_ev["time_s"]
    # ... it flew at 3 m/s until then, and braked to a hover within about a second after
    assert all(v > 2.8 for t, v in speed if t_out - GUID_TIMEOUT_S + 0.2 < t < t_out - 0.05)
    stopped = [t for t, v in speed if t > t_out and v < 0.1]
    assert stopped and stopped[0] - t_out < 2.0
    assert max(-float(r["down_m"]) for r in rows) == pytest.approx(10.0, abs=0.3)
    assert rows[-1]["armed"] == "0"
    assert result["stopped_after"] < GUID_TIMEOUT_S + 3.0  # as the client saw it


def test_ten_vehicles_in_one_process_fly_at_once(tmp_path: Path):
    n = 10
    record = tmp_path / "truth.csv"
    with mock_vehicle("--count", str(n), "--sysid", "1", "--mavlink", "udpin:127.0.0.1:15600", "--layout", "line10",
                      *FAST, *CLIMB, "--param", "GUID_TIMEOUT=1", "--record", str(record), "--quiet"):
        gs = [Gcs(15600 + k, sysid=1 + k) for k in range(n)]
        try:
            def all_(pred) -> bool:
                for g in gs:
                    g.pump()
                return all(pred(g) for g in gs)

            def beat() -> None:
                for g in gs:
                    g.heartbeat()

            beat()
            for g in gs:
                g.request_streams()
            deadline = time.monotonic() + 15
            while not all_(lambda g: g.ekf_uses_gps() and "GLOBAL_POSITION_INT" in g.latest) and time.monotonic() < deadline:
                beat()
                time.sleep(0.1)
            for g in gs:
                assert g.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4) == ACCEPTED
                assert g.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
                assert g.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == ACCEPTED
            deadline = time.monotonic() + 10
            while not all_(lambda g: g.rel_alt_m() > 9.8) and time.monotonic() < deadline:
                time.sleep(0.05)
            assert all_(lambda g: g.rel_alt_m() > 9.8)
            start = [g.local() for g in gs]
            t0 = time.monotonic()
            while time.monotonic() - t0 < 2.0:  # each its own direction, 10 Hz
                for k, g in enumerate(gs):
                    angle = 2 * math.pi * k / n
                    g.velocity(2.0 * math.cos(angle), 2.0 * math.sin(angle), 0)
                    g.pump()
                time.sleep(0.1)
            time.sleep(0.3)
            for k, g in enumerate(gs):
                g.pump()
                dn, de = g.local()[0] - start[k][0], g.local()[1] - start[k][1]
                angle = 2 * math.pi * k / n
                assert 2.0 < math.hypot(dn, de) < 7.0, (k, dn, de)
                assert abs(math.atan2(de, dn) - math.atan2(math.sin(angle), math.cos(angle))) % (2 * math.pi) < 0.1
            for g in gs:
                assert g.command(mavlink.MAV_CMD_NAV_LAND) == ACCEPTED
            deadline = time.monotonic() + 15
            while not all_(lambda g: not g.armed()) and time.monotonic() < deadline:
                beat()
                time.sleep(0.1)
            assert all_(lambda g: not g.armed())
        finally:
            for g in gs:
                g.close()
    rows = list(csv.DictReader(record.open()))
    assert {int(r["sysid"]) for r in rows} == set(range(1, n + 1))
    first = {int(r["sysid"]): r for r in reversed(rows)}
    assert float(first[3]["east_m"]) == 10.0  # line10 layout: 5 m apart


def run_cli(*args: str, timeout_s: float = 10.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mock_vehicle.cli", *args], capture_output=True, text=True, timeout=timeout_s)


@pytest.mark.parametrize("args, needle", [
    (["--param", "NOPE=1"], "NOPE"),
    (["--param", "GUID_TIMEOUT=abc"], "GUID_TIMEOUT"),
    (["--mavlink", "serial:/dev/ttyS0"], "--mavlink"),
    (["--origin", "1,2,x"], "--origin"),
    (["--spawn", "1"], "--spawn"),
    (["--count", "0"], "--count"),
    (["--layout", "/nonexistent/layout.toml"], "layout"),
    (["--autopilot", "inav"], "--autopilot"),
    (["--sensor-name", "WAYTOOLONGNAME"], "--sensor-name"),
    (["--param", "MOCK_BATT_CELLS=16"], "MOCK_BATT_CELLS must be in [1, 14]"),
    (["--param", "MOCK_WIND_N=3e38"], "MOCK_WIND_N"),
    (["--param", "MOCK_GPS_NOISE=3e38"], "MOCK_GPS_NOISE"),
    (["--param", "GUID_TIMEOUT=nan"], "GUID_TIMEOUT must be finite"),
    (["--param", "MOCK_GPS_FIX_S=0"], "MOCK_GPS_FIX_S"),
    (["--autopilot", "px4", "--param", "COM_OBL_RC_ACT=2147483648"], "COM_OBL_RC_ACT"),
    (["--signing-usb-link", "2"], "--signing-usb-link"),
])
def test_cli_errors_are_one_line_without_traceback(args, needle, capsys):
    from mock_vehicle.cli import main

    try:
        code = main(args)
    except SystemExit as exc:  # argparse errors
        code = exc.code
    assert code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mock-vehicle: error:") and needle in lines[0]


def test_default_field_without_field_flag_and_none_turns_the_sensor_off():
    from mock_vehicle.cli import build_parser, make_config

    cfg = make_config(build_parser().parse_args([]))
    assert float(cfg.field_obj.brightness(np.array([0.0, 0.0]))) == pytest.approx(10.0)  # 50 m from the darkest point
    assert float(cfg.field_obj.brightness(np.array([30.0, 40.0]))) == pytest.approx(0.0)
    assert make_config(build_parser().parse_args(["--field", "none"])).field_obj is None


def test_port_in_use_is_a_one_line_error():
    with mock_vehicle("--mavlink", "udpin:127.0.0.1:15510", "--quiet"):
        result = run_cli("--mavlink", "udpin:127.0.0.1:15510")
    assert result.returncode == 1
    assert "15510" in result.stderr and "Traceback" not in result.stderr


def test_sigint_and_sigterm_exit_cleanly():
    import signal

    for sig in (signal.SIGINT, signal.SIGTERM):
        proc = MockProcess(["--mavlink", "udpin:127.0.0.1:15511", "--quiet"])
        try:
            proc.wait_ready()
            assert proc.stdout == ["mock-vehicle: ready 1 vehicles"]
            proc.proc.send_signal(sig)
            assert proc.proc.wait(5) == 0
            time.sleep(0.1)
            assert "Traceback" not in "\n".join(proc.stderr)
        finally:
            proc.stop()
