"""Both backends read what the autopilot says about its estimate (a fake ArduPilot / PX4 cold
boot over real UDP, 10x faster): GPS fix and satellites, EKF_STATUS_REPORT / ESTIMATOR_STATUS
flags, the SYS_STATUS pre-arm bit, lat = lon = 0 before the origin, STATUSTEXT with the arming
refusal, SYSTEM_TIME; and a GPS loss whose GLOBAL_POSITION_INT keeps coming, frozen."""

from __future__ import annotations

import asyncio
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from shiner_uav.agent.health import GPS_LOST, ground_missing, judge_position
from shiner_uav.clock import MonotonicClock
from shiner_uav.link import CommandRejected, SensorSpec, open_link

from ..agent.conftest import base_config
from .fake_autopilot import BOOT_EKF_GPS_S, FakeAutopilot, FakeConfig

SCALE = 0.1  # the ArduCopter cold boot in a tenth of the time: EKF using GPS at 4 s
BOOT_HOLD_S = 6.0  # where the boot waits for the test's link (s of the real timeline)


def run(coro, timeout_s: float = 60.0):
    return asyncio.run(asyncio.wait_for(coro, timeout_s))


async def settled(link, done, timeout_s: float = 5.0):
    """The link's state once `done(state)` holds, or after timeout_s (the asserts then say what is wrong)."""
    deadline = MonotonicClock().now() + timeout_s
    while not done(link.state()) and MonotonicClock().now() < deadline:
        await asyncio.sleep(0.05)
    return link.state()


@pytest.mark.parametrize("backend,flavour", [("pymavlink", "ardupilot"), ("mavsdk", "ardupilot"),
                                             ("pymavlink", "px4"), ("mavsdk", "px4")])
def test_cold_boot_health_reports_reach_the_vehicle_state(udp_port, backend, flavour):
    cfg = base_config()

    async def main():
        # the boot waits at 6 s (HEARTBEAT, EKF 0x00a7, no GPS fix yet) until the link is set up, so a
        # slow start on a loaded machine cannot skip the part of the timeline before the fix
        fake = await FakeAutopilot(udp_port, FakeConfig(flavour=flavour, boot_scale=SCALE,
                                                        boot_hold_s=BOOT_HOLD_S)).start()
        link = open_link(backend, f"udpout:127.0.0.1:{udp_port}", 1, MonotonicClock(), SensorSpec(), None,
                         stream_timeout_s=2.0)
        await link.open()
        try:
            await link.wait_heartbeat(10.0)
            await link.request_streams(10.0, 2.0)
            estimator = mavlink2.MAVLINK_MSG_ID_ESTIMATOR_STATUS if flavour == "px4" else \
                mavlink2.MAVLINK_MSG_ID_EKF_STATUS_REPORT
            assert fake.intervals[estimator] == pytest.approx(0.5)  # at the status rate
            assert fake.intervals[mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT] == pytest.approx(0.1)
            assert fake.intervals[mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME] == pytest.approx(0.5)
            seen: list = []
            deadline = MonotonicClock().now() + 10.0
            while sum(s.position_time_s is not None for _, s, _ in seen) < 5 and MonotonicClock().now() < deadline:
                seen.append((fake.boot_s(), link.state(), MonotonicClock().now()))
                await asyncio.sleep(0.1)
            fake.release_boot()
            refused = None
            while fake.boot_s() < BOOT_EKF_GPS_S + 5:
                s = link.state()
                seen.append((fake.boot_s(), s, MonotonicClock().now()))
                if refused is None and s.prearm_ok and not fake.ready_to_arm():
                    with pytest.raises(CommandRejected) as exc:  # healthy pre-arm bit, EKF not ready yet
                        await link.arm()
                    refused = exc.value
                await asyncio.sleep(0.1)
            early = [(s, mono) for t, s, mono in seen if 0.5 < t < 8.0 and s.position_time_s is not None]
            assert early and all(s.lat_deg == 0.0 and s.lon_deg == 0.0 and s.gps_fix_type == 0 for s, _ in early)
            assert all("position (lat = lon = 0: the EKF has no origin yet)" in ground_missing(s, mono, cfg)
                       for s, mono in early)
            assert any(s.ekf_flags == 0x00a7 for t, s, _ in seen if t < BOOT_EKF_GPS_S - 1)
            assert all(s.prearm_ok is False for t, s, _ in seen if 1.0 < t < 20.0 and s.sys_status_time_s)
            # the boot ends 0.5 s after the EKF uses GPS, a report or two at 2 Hz: wait for them on a slow machine
            final = await settled(link, lambda s: s.ekf_flags == 0x033f and s.prearm_ok is True)
            assert final.gps_fix_type == 3 and final.gps_satellites == 12 and final.ekf_flags == 0x033f
            assert final.prearm_ok is True and final.lat_deg == pytest.approx(47.397742)
            assert final.system_time_unix_s is not None and abs(final.system_time_unix_s - time.time()) < 2.0
            assert refused is not None and refused.result == mavlink2.MAV_RESULT_FAILED
            assert final.arming_text == "PreArm: Need Position Estimate" and final.statustext
            assert ground_missing(final, MonotonicClock().now(), cfg) == []
            await link.arm()
            assert link.state().armed
            # GPS lost: the fix drops, the EKF loses its position, GLOBAL_POSITION_INT goes on, frozen
            fake.gps_lost = True
            await asyncio.sleep(1.5)
            lost = await settled(link, lambda s: s.gps_fix_type == 0 and s.ekf_flags is not None and not s.ekf_flags & 0x10)
            now = MonotonicClock().now()
            assert now - lost.position_time_s < 0.5 and lost.gps_fix_type == 0
            assert judge_position(lost, now, cfg).kind == GPS_LOST
            assert lost.ekf_flags is not None and not lost.ekf_flags & 0x10
        finally:
            await link.close()
            await fake.stop()

    run(main())


@pytest.mark.parametrize("text", [
    "PreArm: Need Position Estimate",  # ArduPilot's periodic report (AP_Arming::check_failed, report=true)
    "Arm: GPS 1: Bad fix",  # ArduPilot during an arming attempt
    "Preflight Fail: No valid global position estimate",  # PX4 1.14 health and arming checks
    "Arming denied: Resolve system health failures first",  # PX4 1.14 commander
])
def test_every_arming_refusal_wording_is_kept_as_the_arming_reason(text):
    from shiner_uav.link.base import is_arming_text
    from shiner_uav.link.telemetry import apply_health

    assert is_arming_text(text)
    fields: dict = {}
    apply_health(fields, "STATUSTEXT", {"text": text.encode() + b"\x00" * 8}.get, 12.5, "ardupilot")
    assert fields["arming_text"] == text and fields["arming_text_time_s"] == 12.5


@pytest.mark.parametrize("text", ["Arming motors", "Disarming motors", "EKF3 IMU0 is using GPS", "Armed by external",
                                  "Throttle armed"])
def test_other_statustexts_are_not_arming_reasons(text):
    from shiner_uav.link.base import is_arming_text

    assert not is_arming_text(text)


def test_a_chunked_statustext_is_reassembled_before_it_is_judged():
    """PX4 1.14's "Arming denied: Resolve system health failures first" is 51 bytes: two chunks."""
    from shiner_uav.link.telemetry import StatustextChunks, apply_health

    text = "Arming denied: Resolve system health failures first"
    chunks = StatustextChunks()
    fields: dict = {}
    apply_health(fields, "STATUSTEXT", {"text": text[:50], "id": 7, "chunk_seq": 0}.get, 1.0, "px4", chunks)
    assert "statustext" not in fields  # more to come
    apply_health(fields, "STATUSTEXT", {"text": text[50:], "id": 7, "chunk_seq": 1}.get, 1.0, "px4", chunks)
    assert fields["statustext"] == text and fields["arming_text"] == text
    # an unchunked text (id 0) in between is taken as it is; a lost last chunk is dropped with the next id
    apply_health(fields, "STATUSTEXT", {"text": "x" * 50, "id": 8, "chunk_seq": 0}.get, 2.0, "px4", chunks)
    apply_health(fields, "STATUSTEXT", {"text": "Takeoff denied! Please disarm and retry", "id": 0}.get, 2.1,
                 "px4", chunks)
    assert fields["statustext"] == "Takeoff denied! Please disarm and retry"
    apply_health(fields, "STATUSTEXT", {"text": "y" * 20, "id": 9, "chunk_seq": 0}.get, 2.2, "px4", chunks)
    assert fields["statustext"] == "y" * 20
