"""The same flight driven by the mavsdk package (Action, Telemetry, Offboard), both flavours."""

from __future__ import annotations

import asyncio
import json
import math
from pathlib import Path

import pytest


from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.plugins.action import ActionError  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.plugins.offboard import VelocityNedYaw  # noqa: E402

from tests.mock_vehicle.proc import FAST, mock_vehicle  # noqa: E402

FLAVOUR_ARGS = {
    "ardupilot": ["--param", "PILOT_SPEED_UP=500", "--param", "WPNAV_SPEED_UP=500", "--param", "WPNAV_SPEED_DN=500",
                  "--param", "LAND_SPEED=200", "--param", "LAND_ALT_LOW=200"],
    "px4": ["--param", "MPC_TKO_SPEED=3", "--param", "MPC_Z_VEL_MAX_DN=3", "--param", "MPC_LAND_SPEED=2", "--param", "MPC_LAND_ALT1=2"],
}


async def wait_for(pred, timeout_s: float, period_s: float = 0.1) -> bool:
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while loop.time() < deadline:
        if await pred():
            return True
        await asyncio.sleep(period_s)
    return await pred()


async def fly(port: int) -> dict[str, float]:
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as m:
        await m.add_any_connection(f"udpout://127.0.0.1:{port}")
        system = await m.first_autopilot(timeout_s=10)
        assert system is not None
        action, offboard, telemetry = ActionAsync(system), OffboardAsync(system), TelemetryAsync(system)

        # MAVSDK asks for nothing on its own; ArduPilot streams nothing unasked (PX4 streams by default)
        await telemetry.set_rate_position(10.0)
        await telemetry.set_rate_position_velocity_ned(10.0)

        async def have_position() -> bool:
            lat = (await telemetry.position()).latitude_deg
            return math.isfinite(lat) and lat != 0.0

        assert await wait_for(have_position, 10)
        await action.set_takeoff_altitude(10.0)
        refused = 0
        loop = asyncio.get_running_loop()
        deadline = loop.time() + 20
        async def climbing() -> bool:
            return (await telemetry.position()).relative_altitude_m > 0.5

        while True:  # the autopilot refuses until its EKF uses the GPS, as a real one does
            try:
                await action.arm()
                await action.takeoff()
                if await wait_for(climbing, 3):
                    break
            except ActionError:
                pass
            refused += 1
            assert loop.time() < deadline
            await asyncio.sleep(0.5)

        async def at_altitude() -> bool:
            return (await telemetry.position()).relative_altitude_m > 9.7

        assert await wait_for(at_altitude, 15)
        start = (await telemetry.position_velocity_ned()).position
        await offboard.set_velocity_ned(VelocityNedYaw(3.0, 0.0, 0.0, 0.0))
        await offboard.start()
        assert await offboard.is_active()
        await asyncio.sleep(3.0)
        pv = await telemetry.position_velocity_ned()
        moved_n = pv.position.north_m - start.north_m
        moved_e = pv.position.east_m - start.east_m
        speed_n = pv.velocity.north_m_s
        await offboard.stop()
        await action.land()

        async def disarmed() -> bool:
            return not await telemetry.armed()

        assert await wait_for(disarmed, 20)
        return {"moved_n": moved_n, "moved_e": moved_e, "speed_n": speed_n, "refused": refused}


@pytest.mark.parametrize("flavour, port", [("ardupilot", 15700), ("px4", 15710)])
def test_mavsdk_flight(flavour: str, port: int, tmp_path: Path):
    events = tmp_path / "events.jsonl"
    with mock_vehicle("--autopilot", flavour, "--mavlink", f"udpin:127.0.0.1:{port}", *FAST, *FLAVOUR_ARGS[flavour],
                      "--events", str(events), "--quiet"):
        result = asyncio.run(asyncio.wait_for(fly(port), 60))
    assert result["speed_n"] == pytest.approx(3.0, abs=0.2)
    assert 5.5 < result["moved_n"] < 11.0 and abs(result["moved_e"]) < 0.3
    modes = [e["mode"] for e in map(json.loads, events.read_text().splitlines()) if e["event"] == "mode_change"]
    assert ("GUIDED" if flavour == "ardupilot" else "OFFBOARD") in modes
    assert "LAND" in modes
