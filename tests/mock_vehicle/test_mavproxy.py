"""A real ground station: MAVProxy 1.8.75 drives the mock through a pilot's session, both flavours.

Connect, parameters (the FTP NAK makes the parameter-list fallback immediate), `param
show` / `param set`, mode changes, `arm throttle` (retried until the EKF is ready, as a
pilot would), `takeoff 10`, loiter, land, and the mission, fence and rally lists, with
no warning printed. On PX4 the modes are set with `long DO_SET_MODE ...` (MAVProxy's
named PX4 modes pass the mode tuple as a float) and the take-off altitude is AMSL.
"""

from __future__ import annotations

import json
import os
import queue
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tests.mock_vehicle.proc import FAST, mock_vehicle

MAVPROXY = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent)) or shutil.which("mavproxy.py")
pytestmark = pytest.mark.skipif(MAVPROXY is None, reason="MAVProxy is not installed")
WARNINGS = ("fence breach", "timed out", "FTP", "Failed", "failed", "error", "Error", "no link", "link 1 down",
            "Traceback", "Exception", "Unknown command", "PreArm")


class MavProxy:
    """MAVProxy on a pipe: commands in, lines out (kept, and matched by `expect`)."""

    def __init__(self, port: int, workdir: Path) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, MAVPROXY, f"--master=udpout:127.0.0.1:{port}", "--no-state", "--streamrate=4"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=workdir,
            env={**os.environ, "PYTHONUNBUFFERED": "1", "HOME": str(workdir)})
        self.lines: list[str] = []
        self._queue: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._pump, daemon=True).start()

    def _pump(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))
            self._queue.put(line)

    def send(self, command: str) -> None:
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def expect(self, text: str, timeout_s: float = 20.0) -> str:
        """The first line from now on that contains text; AssertionError naming what came instead."""
        deadline = time.monotonic() + timeout_s
        seen = []
        while time.monotonic() < deadline:
            try:
                line = self._queue.get(timeout=0.1)
            except queue.Empty:
                continue
            seen.append(line.strip())
            if text in line:
                return line
        raise AssertionError(f"MAVProxy did not print {text!r} in {timeout_s} s; got {seen[-15:]}")

    def until(self, command: str, text: str, every_s: float = 1.5, timeout_s: float = 30.0) -> str:
        """Send command every every_s until a line contains text."""
        deadline = time.monotonic() + timeout_s
        while True:
            self.send(command)
            try:
                return self.expect(text, every_s)
            except AssertionError:
                if time.monotonic() > deadline:
                    raise

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.proc.stdin.close()  # end of input: MAVProxy unloads its modules and exits
                self.proc.wait(10)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait(5)


def session(flavour: str, mp: MavProxy) -> float:
    """The pilot's session; returns the seconds from the vehicle detected to the parameters received."""
    mp.expect("online system", 20)
    t0 = time.monotonic()
    mp.expect("Received", 10)  # "Received N parameters": no FTP timeout first
    t_params = time.monotonic() - t0
    timeout_param = "GUID_TIMEOUT" if flavour == "ardupilot" else "COM_OF_LOSS_T"
    mp.send(f"param show {timeout_param}")
    mp.expect(f"{timeout_param:16s} {'3.0' if flavour == 'ardupilot' else '1.0'}", 5)
    mp.send(f"param set {timeout_param} 2")
    time.sleep(0.5)
    mp.send(f"param show {timeout_param}")
    mp.expect(f"{timeout_param:16s} 2.0", 5)
    if flavour == "ardupilot":
        mp.send("mode guided")
        mp.expect("Mode GUIDED", 10)
        mp.until("arm throttle", "ARMED", timeout_s=30)
        mp.send("takeoff 10")
        mp.expect("NAV_TAKEOFF: ACCEPTED", 10)
        time.sleep(4)
        mp.send("mode loiter")
        mp.expect("Mode LOITER", 10)
        time.sleep(1)
        mp.send("mode land")
        mp.expect("Mode LAND", 10)
    else:
        mp.until("arm throttle", "ARMED", timeout_s=30)
        mp.send("takeoff 594")  # AMSL on PX4: 10 m above the 584 m field
        mp.expect("NAV_TAKEOFF: ACCEPTED", 10)
        mp.expect("Mode TAKEOFF", 10)
        time.sleep(3)
        mp.send("long DO_SET_MODE 1 4 3")  # AUTO.LOITER (Hold)
        mp.expect("Mode LOITER", 15)
        mp.send("long DO_SET_MODE 1 4 6")  # AUTO.LAND
        mp.expect("Mode LAND", 10)
    mp.expect("DISARMED", 40)
    for command, text in (("wp list", "waypoints"), ("fence list", "fence items"), ("rally list", "rally items")):
        mp.send(command)
        mp.expect(text, 10)
    return t_params


@pytest.mark.parametrize("flavour, port", [("ardupilot", 15820), ("px4", 15830)])
def test_mavproxy_pilot_session(flavour: str, port: int, tmp_path: Path):
    events = tmp_path / "events.jsonl"
    extra = ["--param", "LAND_SPEED=200", "--param", "WPNAV_SPEED_DN=500"] if flavour == "ardupilot" else \
        ["--param", "MPC_LAND_SPEED=2", "--param", "MPC_Z_VEL_MAX_DN=3", "--param", "MIS_TAKEOFF_ALT=5"]
    with mock_vehicle("--autopilot", flavour, "--mavlink", f"udpin:127.0.0.1:{port}", *FAST, *extra,
                      "--events", str(events), "--quiet"):
        mp = MavProxy(port, tmp_path)
        try:
            t_params = session(flavour, mp)
        finally:
            mp.close()
    assert t_params < 5.0  # was 12-13 s while MAVLink FTP went unanswered
    warnings = [line for line in mp.lines if any(w in line for w in WARNINGS)]
    if flavour == "px4":  # MAVProxy says so of any vehicle without ARMING_CHECK / ARMING_SKIPCHK, a real PX4 too
        mp.lines = [line for line in mp.lines if "Arming checks disabled" not in line]
    assert warnings == [], warnings
    assert not any("Arming checks disabled" in line for line in mp.lines)
    names = [e["event"] for e in map(json.loads, events.read_text().splitlines())]
    for name in ("arm", "takeoff", "land", "disarm"):
        assert name in names, names
