"""The autopilot's parts on a fake clock: estimator, stream scheduler, battery, monitors, wire, signing."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mock_vehicle import wire
from mock_vehicle.battery import ArduPilotLevels, Battery, Px4Levels
from mock_vehicle.estimator import ARDUCOPTER_4_5, PX4_1_14, Estimator
from mock_vehicle.monitors import EkfMonitor, FenceMonitor, LinkMonitor
from mock_vehicle.signing import ONE_MINUTE, SigningPolicy, signing_timestamp_now
from mock_vehicle.streams import StreamScheduler

KEY = bytes(range(32))


def walk(est: Estimator, until_s: float, dt: float = 0.05, lost=lambda t: False, glitch=lambda t: False) -> list[str]:
    texts = []
    t = est.t_s
    while t < until_s - 1e-9:
        t = round(t + dt, 6)
        est.update(t, lost(t), glitch(t))
        texts += est.take_texts()
    return texts


def test_arducopter_cold_boot_timeline_at_scale_one():
    est = Estimator(ARDUCOPTER_4_5, 1.0)
    assert walk(est, 0.95) == [] and not est.answering
    walk(est, 1.0)
    assert est.answering and est.flags() == 0
    walk(est, 2.5)
    assert est.flags() == 0x0400  # EKF_UNINITIALIZED
    walk(est, 5.0)
    assert est.flags() == 0x00A7 and est.gps_quality()[0] == 0
    texts = walk(est, 9.0)
    assert est.gps_quality()[0] == 3 and est.gps_quality()[1] == 6 and not est.origin_set
    texts += walk(est, 19.0)
    assert est.origin_set and "EKF3 IMU0 origin set" in texts and not est.sensors_ok
    walk(est, 22.0)
    assert est.sensors_ok and not est.using_gps and est.flags() == 0x00A7
    texts = walk(est, 40.0)
    assert est.using_gps and est.flags() == 0x033F and texts == ["EKF3 IMU0 is using GPS"]
    fix, sats, hdop, _ = est.gps_quality()
    assert (fix, sats) == (3, 12) and hdop == 80  # the constellation filled in: HDOP 0.8


def test_boot_scale_shortens_every_phase_and_cannot_undo_them():
    est = Estimator(ARDUCOPTER_4_5, 0.05)
    walk(est, 2.0)
    assert est.using_gps and est.origin_set
    est.set_scale(10.0)  # a later change affects only what is still ahead
    walk(est, 2.5)
    assert est.answering and est.using_gps and est.gps_quality()[0] == 3


def test_px4_fuses_gps_ten_seconds_after_the_fix():
    est = Estimator(PX4_1_14, 1.0)
    walk(est, 2.0)
    assert est.flags() == 0xA5  # attitude, vertical velocity and position, constant position mode
    walk(est, 3.0)
    assert est.fix and not est.using_gps
    walk(est, 13.0)
    assert est.using_gps and est.flags() == 0x033F


def test_gps_loss_dead_reckoning_then_constant_position_then_regain():
    est = Estimator(ARDUCOPTER_4_5, 0.01)
    walk(est, 1.0)
    lost = lambda t: 2.0 <= t < 10.0  # noqa: E731
    walk(est, 2.0, lost=lost)
    assert est.gps_quality()[:2] == (1, 0) and est.flags() == 0x033F & ~0x210 and est.position_known
    texts = walk(est, 7.05, lost=lost)
    assert est.flags() == 0x00A7 and not est.position_known and texts == ["EKF3 IMU0 stopped aiding"]
    assert est.variances()[1] > 0.5
    walk(est, 10.9, lost=lost)
    assert not est.using_gps  # the fix must be good for REGAIN_S first
    texts = walk(est, 11.1, lost=lost)
    assert est.using_gps and texts == ["EKF3 IMU0 is using GPS"]
    walk(est, 12.0, glitch=lambda t: True)
    assert est.flags() & 0x8000


def test_restart_forgets_everything():
    est = Estimator(ARDUCOPTER_4_5, 0.01)
    walk(est, 1.0)
    est.restart()
    assert not (est.answering or est.origin_set or est.using_gps) and est.gps_quality()[0] == 0


def test_stream_scheduler_keeps_rates_per_link():
    s = StreamScheduler({33: 0.2}, links=(0, 1), now_s=0.0)
    s.set_interval(1, 33, 1.0, 0.0)
    s.set_interval(1, 30, 0.5, 0.0)
    sent: dict[tuple[int, int], int] = {}
    for k in range(1, 201):  # 10 s at 20 Hz
        for key in s.due(k * 0.05):
            sent[key] = sent.get(key, 0) + 1
    assert sent == {(0, 33): 51, (1, 33): 11, (1, 30): 21}  # the first at once, then one per interval to t = 10 s
    assert s.interval_s(0, 33) == 0.2 and s.interval_s(1, 33) == 1.0 and s.interval_s(0, 30) is None
    s.reset_message(1, 33, 10.0)
    assert s.interval_s(1, 33) == 0.2
    s.set_interval(0, 33, None, 10.0)
    assert (0, 33) not in s.due(20.0)
    s.reset(20.0)
    assert s.interval_s(0, 33) == 0.2 and s.interval_s(1, 30) is None


def test_stream_scheduler_does_not_burst_after_a_stall():
    s = StreamScheduler({33: 0.1}, now_s=0.0)
    s.due(0.0)
    assert s.due(5.0) == [(0, 33)]  # one message, not 50
    assert s.due(5.05) == [] and s.due(5.1) == [(0, 33)]


def test_battery_voltage_curve_and_levels():
    b = Battery()
    b.update(0.1, 18.0, 3, 3300)
    assert b.voltage_v == pytest.approx(3 * 4.2 - 0.0015 * 3 * 18, abs=0.01) and b.remaining_pct(3300) == 100
    b.used_mah = 0.95 * 3300
    b.update(0.1, 18.0, 3, 3300)
    assert b.voltage_v < 10.5 and b.remaining_pct(3300) == 5
    ap = ArduPilotLevels()
    assert ap.update(0.0, b, 3300, 10.5, 0.0, 0.0, 0.0, 10.0) is None  # low voltage must last BATT_LOW_TIMER
    assert ap.update(9.9, b, 3300, 10.5, 0.0, 0.0, 0.0, 10.0) is None
    assert ap.update(10.0, b, 3300, 10.5, 0.0, 0.0, 0.0, 10.0) == "low"
    assert ap.update(10.1, b, 3300, 10.5, 0.0, 0.0, 200.0, 10.0) == "critical"  # mAh: at once
    px4 = Px4Levels()
    assert [px4.update(b, 3300, 0.15, 0.07, 0.06) for _ in range(4)] == ["low", "critical", "emergency", None]


def test_fence_link_and_ekf_monitors():
    f = FenceMonitor()
    assert f.check(10, 5, 30, 20) is None and f.check(31, 5, 30, 20) == ("breach", "circle")
    assert f.check(40, 5, 30, 20) is None and f.check(10, 5, 30, 20) == ("clear", "circle")
    assert f.check(10, 25, None, 20) == ("breach", "ceiling")
    link = LinkMonitor()
    assert link.check(10.0, link.last_heard_s(sysid=255), 5.0) is None  # never heard: nothing to lose
    link.heard((255, 190), 1.0)
    assert link.check(6.0, link.last_heard_s(sysid=255), 5.0) is None
    assert link.check(6.2, link.last_heard_s(sysid=255), 5.0)[0] == "lost"
    link.heard((255, 190), 7.0)
    assert link.check(7.1, link.last_heard_s(sysid=255), 5.0)[0] == "regained"
    ekf = EkfMonitor()
    results = [ekf.check(0.1 * k, True, True, False, True) for k in range(12)]
    assert results.count("failsafe") == 1 and results.index("failsafe") == 9  # the 10th failed check at 10 Hz
    assert EkfMonitor().check(0.0, True, True, False, False) is None  # FS_EKF_THRESH 0: disabled


def test_wire_clamps_every_field_to_its_type():
    mav = mavlink.MAVLink(None, 1, 1)
    gpi = mavlink.MAVLink_global_position_int_message(0, 10 ** 12, -(10 ** 12), 1, 2, 50_000, -50_000, 3, 99999)
    buf, clamped = wire.pack(gpi, mav)
    assert clamped >= 5
    out = mavlink.MAVLink(None).decode(bytearray(buf))
    assert (out.lat, out.lon, out.vx, out.vy, out.hdg) == (2 ** 31 - 1, -(2 ** 31), 32767, -32768, 65535)
    st = mavlink.MAVLink_sys_status_message(1, 1, 1, 1, 16 * 4200, 1e9, 300, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    out = mavlink.MAVLink(None).decode(bytearray(wire.pack(st, mav)[0]))
    assert (out.voltage_battery, out.current_battery, out.battery_remaining) == (65535, 32767, 127)
    nvf = mavlink.MAVLink_named_value_float_message(0, b"A-VERY-LONG-NAME", 3e39)
    out = mavlink.MAVLink(None).decode(bytearray(wire.pack(nvf, mav)[0]))
    assert out.name == "A-VERY-LON" and out.value == pytest.approx(3.4028234663852886e38)
    nan_int = mavlink.MAVLink_gps_raw_int_message(0, 3, math.nan, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    assert mavlink.MAVLink(None).decode(bytearray(wire.pack(nan_int, mav)[0])).lat == 0


def _signed(policy_key: bytes, msg, timestamp: int, link_id: int = 2, src=(255, 190)) -> bytes:
    mav = mavlink.MAVLink(None, *src)
    mav.signing.secret_key, mav.signing.sign_outgoing = policy_key, True
    mav.signing.link_id, mav.signing.timestamp = link_id, timestamp
    return bytes(msg.pack(mav))


def test_signing_policy_follows_ardupilot_rules():
    hb = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
    p = SigningPolicy(usb_link=0)
    assert p.check(b"anything", 0, 1) is None  # no key: everything goes
    now = signing_timestamp_now()
    p.set_key(KEY, now)
    unsigned = bytes(hb.pack(mavlink.MAVLink(None, 255, 190)))
    assert p.check(unsigned, 0, 1) == "unsigned" and p.check(unsigned, 0, 0) is None  # link 0 is USB
    radio = bytes(mavlink.MAVLink_radio_status_message(1, 2, 3, 4, 5, 6, 7).pack(mavlink.MAVLink(None, 51, 68)))
    assert p.check(radio, 109, 1) is None
    assert p.check(_signed(bytes(32), hb, now), 0, 1) == "bad_signature"
    good = _signed(KEY, hb, now + 10)
    assert p.check(good, 0, 1) is None and p.check(good, 0, 1) == "replay"
    assert p.check(_signed(KEY, hb, now - 2 * ONE_MINUTE, src=(200, 1)), 0, 1) == "old_timestamp"
    # a forger without the key cannot push a stream forward and lock the real sender out
    assert p.check(_signed(bytes(32), hb, 2 ** 47), 0, 1) == "bad_signature"
    assert p.check(_signed(KEY, hb, now + 20), 0, 1) is None
    assert p.timestamp >= now + 20
    for k in range(20):
        p.check(_signed(KEY, hb, now + 100 + k, src=(100 + k, 1)), 0, 1)
    assert p.counters["no_signing_streams"] > 0  # MAVLINK_MAX_SIGNING_STREAMS: 16
    assert p.counters == {**p.counters, "unsigned": 1, "bad_signature": 2, "replay": 1, "old_timestamp": 1}
