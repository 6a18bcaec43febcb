"""Both link backends fly a real `mock-vehicle` process (ArduPilot and PX4 flavours) over UDP:
take control, arm, take off, fly a velocity setpoint, land, disarm. One mock process per flavour
runs two vehicles; pymavlink flies sysid 1 while mavsdk flies sysid 2, at the same time."""

from __future__ import annotations

import asyncio
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from shiner_uav.clock import MonotonicClock
from shiner_uav.link import SensorSpec, open_link


ORIGIN = (47.397742, 8.545594, 488.0)
ALT_M = 2.5


def _mock_vehicle_cmd() -> list[str] | None:
    exe = Path(sys.executable).with_name("mock-vehicle")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("mock-vehicle")
    return [found] if found else None


MOCK = _mock_vehicle_cmd()
pytestmark = pytest.mark.skipif(MOCK is None, reason="mock-vehicle is not installed")


def _mock_port() -> int:
    """The first of two free UDP ports in 16900-16999 (apart from the in-process fake-autopilot tests)."""
    import socket

    for offset in range(0, 98, 2):
        port = 16900 + (os.getpid() * 2 + offset) % 98
        socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]
        try:
            for i, sock in enumerate(socks):
                sock.bind(("127.0.0.1", port + i))
            return port
        except OSError:
            continue
        finally:
            for sock in socks:
                sock.close()
    raise RuntimeError("no two free UDP ports in 16900-16999")


@pytest.fixture
def mock_vehicle(request):
    """Start mock-vehicle with the flavour in request.param; yield its port; always kill it."""
    flavour = request.param
    port = _mock_port()
    params = ["MOCK_BOOT_SCALE=0.05"]  # the EKF uses GPS at 2 s (the boot is not the subject here)
    params += ["LAND_SPEED=200", "WPNAV_SPEED_UP=300"] if flavour == "ardupilot" else \
        ["MPC_LAND_SPEED=2.0", "COM_DISARM_LAND=0.5", "COM_OF_LOSS_T=3.0"]  # lenient on a loaded CI box
    cmd = [*MOCK, "--sysid", "1", "--count", "2", "--mavlink", f"udpin:127.0.0.1:{port}", "--autopilot", flavour,
           "--origin", ",".join(map(str, ORIGIN)), "--quiet"]
    for p in params:
        cmd += ["--param", p]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        import selectors

        deadline = time.monotonic() + 40.0  # generous: a loaded CI box starts Python slowly
        line = ""
        with selectors.DefaultSelector() as sel:
            sel.register(proc.stdout, selectors.EVENT_READ)
            while time.monotonic() < deadline and sel.select(timeout=max(0.0, deadline - time.monotonic())):
                line = proc.stdout.readline()
                if "ready" in line or not line:
                    break
        if "mock-vehicle: ready" not in line:
            proc.kill()
            raise RuntimeError(f"mock-vehicle did not start: {line!r} {proc.stderr.read()[-2000:]}")
        yield flavour, port
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(5.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5.0)


def _estimate_ready(v) -> bool:
    """A 3D fix, an EKF absolute horizontal position not in constant position mode, pre-arm healthy."""
    return (v.gps_fix_type >= 3 and v.position_time_s is not None and v.ekf_flags is not None
            and bool(v.ekf_flags & 0x10) and not v.ekf_flags & 0x80 and v.prearm_ok is not False)


def _north_m(lat_deg: float) -> float:
    return (lat_deg - ORIGIN[0]) * math.pi / 180.0 * 6_378_137.0


async def _until(predicate, timeout_s: float, what: str, link) -> None:
    end = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > end:
            raise AssertionError(f"{what} not reached in {timeout_s} s: {link.state()}")
        await asyncio.sleep(0.05)


async def _fly(backend: str, flavour: str, port: int, sysid: int) -> None:
    link = open_link(backend, f"udpout:127.0.0.1:{port}", sysid, MonotonicClock(), SensorSpec(), None)
    setpoint = [0.0, 0.0, 0.0]
    streaming = False

    async def stream() -> None:  # what the agent does: re-send the setpoint at 10 Hz
        while True:
            if streaming:
                link.send_velocity_ned(*setpoint)
            await asyncio.sleep(0.1)

    await link.open()
    streamer = asyncio.ensure_future(stream())
    try:
        await link.wait_heartbeat(10.0)
        await link.request_streams(10.0)
        assert link.state().autopilot == flavour
        # the strict mock refuses arming until its estimator uses the GPS: wait for what it reports
        await _until(lambda: _estimate_ready(link.state()), 20.0, "EKF using GPS and pre-arm checks", link)
        if flavour == "px4":
            streaming = True  # OFFBOARD needs a setpoint stream first
            await asyncio.sleep(1.2)
        await link.take_control()
        assert link.state().mode == ("GUIDED" if flavour == "ardupilot" else "OFFBOARD")
        await link.arm()
        assert link.state().armed
        if flavour == "ardupilot":
            await link.takeoff(ALT_M)
        else:
            setpoint[:] = [0.0, 0.0, -2.0]  # PX4: climb in OFFBOARD with velocity setpoints
        await _until(lambda: link.state().relative_alt_m >= ALT_M - 0.3, 20.0, "take-off altitude", link)
        assert link.state().in_air is True
        north0 = _north_m(link.state().lat_deg)
        setpoint[:] = [2.0, 0.0, 0.0]
        streaming = True
        await _until(lambda: _north_m(link.state().lat_deg) - north0 > 1.5, 15.0, "1.5 m north", link)
        assert link.state().vn_mps > 0.5
        setpoint[:] = [0.0, 0.0, 0.0]
        streaming = False
        await link.set_mode("LAND")
        assert link.state().mode == "LAND"
        await _until(lambda: link.state().in_air is False, 20.0, "touchdown", link)
        if link.state().armed:
            await _until(lambda: not link.state().armed, 5.0, "disarm after landing", link)
        assert link.state().relative_alt_m < 0.3
    finally:
        streamer.cancel()
        await link.close()


@pytest.mark.parametrize("mock_vehicle", ["ardupilot", "px4"], indirect=True)
def test_both_backends_take_off_fly_and_land_on_the_mock(mock_vehicle):
    flavour, port = mock_vehicle

    async def both():
        results = await asyncio.gather(_fly("pymavlink", flavour, port, 1), _fly("mavsdk", flavour, port + 1, 2),
                                       return_exceptions=True)
        for backend, result in zip(("pymavlink", "mavsdk"), results):
            if isinstance(result, BaseException):
                raise AssertionError(f"{backend} on {flavour}: {result!r}") from result

    asyncio.run(asyncio.wait_for(both(), 90.0))
