"""Every preflight check, pure, on made-up facts: each made to PASS and to FAIL (and WARN where it has one),
naming the parameter or the number; the report and the exit status."""

from __future__ import annotations

import math

import pytest

from shiner_uav.core.geodesy import GeoPoint
from shiner_uav.ground import checks_autopilot as ap
from shiner_uav.ground import checks_live as live
from shiner_uav.ground.checklist import FAIL, PASS, WARN, BusFacts, Facts, SensorFacts, SigningFacts, exit_status, \
    json_report, run_checks, text_report
from tests.agent.conftest import base_config

REF = GeoPoint(lat_deg=47.397742, lon_deg=8.545594, alt_m=488.0)
AP_DEFAULTS = {"SYSID_THISMAV": 3.0, "GUID_TIMEOUT": 3.0, "FENCE_ENABLE": 0.0, "FENCE_TYPE": 7.0, "FENCE_ALT_MAX": 100.0,
               "FENCE_ACTION": 1.0, "BATT_MONITOR": 4.0, "BATT_FS_LOW_ACT": 0.0, "BATT_FS_CRT_ACT": 0.0,
               "BATT_LOW_VOLT": 10.5, "BATT_LOW_MAH": 0.0, "BATT_CRT_VOLT": 0.0, "BATT_CRT_MAH": 0.0}
PX4_DEFAULTS = {"MAV_SYS_ID": 3.0, "COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 0.0, "GF_ACTION": 2.0,
                "GF_MAX_VER_DIST": 0.0, "COM_LOW_BAT_ACT": 0.0, "BAT_LOW_THR": 0.15, "BAT_CRIT_THR": 0.07}
STREAMS = {"GLOBAL_POSITION_INT": (10.0, 9.9), "GPS_RAW_INT": (2.0, 2.0), "SYS_STATUS": (2.0, 2.0),
           "EXTENDED_SYS_STATE": (2.0, 2.0), "BATTERY_STATUS": (2.0, 2.0), "SYSTEM_TIME": (2.0, 2.0),
           "EKF_STATUS_REPORT": (2.0, 2.0)}


def facts(**kw) -> Facts:
    """A healthy ArduPilot vehicle 20 m from the reference point, everything fine."""
    base = dict(sysid=3, connect="udpout:127.0.0.1:14550", cfg=base_config(reference=None), reference=REF,
                heartbeat=True, flavour="ardupilot", mode="STABILIZE", params=dict(AP_DEFAULTS), streams=dict(STREAMS),
                sensor=SensorFacts("NAMED_VALUE_FLOAT 'LIGHT'", [1.0, 1.2, 1.1, 1.3] * 4, 0, 3.0), gps_fix=3,
                satellites=12, hdop=1.2, ekf_flags=0x033F, prearm_ok=True, lat_deg=REF.lat_deg + 20 / 111_195,
                lon_deg=REF.lon_deg, alt_amsl_m=488.0, relative_alt_m=0.0, clock_offset_s=0.02,
                bus=BusFacts("s", True, "signed: ...", others={4: "state, status"}, window_s=5.0),
                signing=SigningFacts("--signing-key k", False, 40, 0))
    params = kw.pop("params", {})
    base.update(kw)
    f = Facts(**base)
    f.params.update(params)
    return f


def one(check, f: Facts):
    c = check(f)
    return c.verdict, c.detail


def test_a_healthy_vehicle_passes_every_check_and_the_report_says_ready():
    f = facts(params={"FENCE_ENABLE": 1.0, "BATT_FS_LOW_ACT": 2.0, "BATT_FS_CRT_ACT": 1.0, "BATT_CRT_VOLT": 9.6})
    checks = run_checks(f)
    assert [c.verdict for c in checks] == [PASS] * len(checks), [c for c in checks if c.verdict != PASS]
    assert exit_status(checks) == 0
    text = text_report(f, checks)
    assert text.splitlines()[0] == "preflight of sysid 3 on udpout:127.0.0.1:14550 (ArduPilot)"
    assert text.splitlines()[-1] == "18 checks: 18 PASS, 0 WARN, 0 FAIL -> ready"
    js = json_report(f, checks)
    assert js["ok"] and len(js["checks"]) == 18 and js["streams"]["GLOBAL_POSITION_INT"]["measured_hz"] == 9.9


def test_any_fail_makes_the_exit_status_1_and_is_named_in_the_verdict():
    checks = run_checks(facts(armed=True, params={"GUID_TIMEOUT": 10.0}))
    assert exit_status(checks) == 1
    assert text_report(facts(), checks).splitlines()[-1].endswith("NOT READY: fix armed, setpoint_timeout")


def test_heartbeat_and_sysid():
    assert one(live.heartbeat, facts())[0] == PASS
    silent = facts(heartbeat=False, other_autopilots={2: 5}, connect_error="no HEARTBEAT from system 3")
    verdict, detail = one(live.heartbeat, silent)
    assert verdict == FAIL and "heard an autopilot with sysid 2 instead" in detail
    verdict, detail = one(ap.sysid, silent)
    assert verdict == FAIL and "the autopilot on this link is sysid 2, not 3" in detail and "SYSID_THISMAV = 3" in detail
    assert one(ap.sysid, facts()) == (PASS, "SYSID_THISMAV = 3")
    assert one(ap.sysid, facts(params={"SYSID_THISMAV": 7.0})) == (FAIL, "SYSID_THISMAV = 7, not 3")
    assert one(ap.sysid, facts(params={"SYSID_THISMAV": None}))[0] == WARN
    px4 = facts(flavour="px4", params={**PX4_DEFAULTS, "MAV_SYS_ID": 9.0})
    assert one(ap.sysid, px4) == (FAIL, "MAV_SYS_ID = 9, not 3")


def test_armed():
    assert one(live.armed, facts())[0] == PASS
    assert one(live.armed, facts(armed=True))[0] == FAIL


@pytest.mark.parametrize("value,verdict,needle", [
    (3.0, PASS, "GUID_TIMEOUT = 3 s"), (1.0, PASS, "GUID_TIMEOUT = 1 s"), (10.0, FAIL, "keeps flying its last velocity for 10 s"),
    (5.0, FAIL, "GUID_TIMEOUT = 5 s"), (0.5, WARN, "shorter than 1 s"), (None, WARN, "could not read GUID_TIMEOUT"),
])
def test_setpoint_timeout_on_ardupilot(value, verdict, needle):
    v, detail = one(ap.setpoint_timeout, facts(params={"GUID_TIMEOUT": value}))
    assert v == verdict and needle in detail, detail


@pytest.mark.parametrize("loss,act,verdict,needle", [
    (1.0, 0, PASS, "then Position mode (COM_OBL_RC_ACT = 0)"), (1.0, 4, PASS, "then Land"),
    (10.0, 4, FAIL, "COM_OF_LOSS_T = 10 s"), (1.0, 6, FAIL, "COM_OBL_RC_ACT = 6 (Terminate)"),
    (1.0, 2, WARN, "needs a pilot on the sticks"),
])
def test_setpoint_timeout_on_px4(loss, act, verdict, needle):
    f = facts(flavour="px4", params={**PX4_DEFAULTS, "COM_OF_LOSS_T": loss, "COM_OBL_RC_ACT": float(act)})
    v, detail = one(ap.setpoint_timeout, f)
    assert v == verdict and needle in detail, detail


@pytest.mark.parametrize("params,verdict,needle", [
    ({}, WARN, "FENCE_ENABLE = 0, ArduPilot's default"),
    ({"FENCE_ENABLE": 1.0}, PASS, "fence enabled: RTL or Land above FENCE_ALT_MAX = 100 m (highest layer 25 m)"),
    ({"FENCE_ENABLE": 1.0, "FENCE_ALT_MAX": 20.0}, FAIL, "FENCE_ALT_MAX = 20 m is below the highest layer (25 m) + 3 m"),
    ({"FENCE_ALT_MAX": 20.0}, WARN, "raise FENCE_ALT_MAX (20 m) above 28 m before enabling it"),
    ({"FENCE_ENABLE": 1.0, "FENCE_TYPE": 6.0}, WARN, "without an altitude limit"),
    ({"FENCE_ENABLE": 1.0, "FENCE_ACTION": 0.0}, WARN, "report only"),
    ({"FENCE_ENABLE": 1.0, "FENCE_ALT_MAX": 150.0}, WARN, "above the ceiling hard_limits.ceiling_m = 120 m"),
])
def test_fence_on_ardupilot(params, verdict, needle):
    v, detail = one(ap.fence, facts(params=params))
    assert v == verdict and needle in detail, detail


@pytest.mark.parametrize("action,vert,verdict,needle", [
    (2, 0.0, WARN, "GF_MAX_VER_DIST = 0 (no limit)"), (3, 60.0, PASS, "geofence Return at 60 m"),
    (3, 20.0, FAIL, "GF_MAX_VER_DIST = 20 m is below the highest layer"), (0, 60.0, WARN, "GF_ACTION = 0 (none)"),
])
def test_fence_on_px4(action, vert, verdict, needle):
    f = facts(flavour="px4", params={**PX4_DEFAULTS, "GF_ACTION": float(action), "GF_MAX_VER_DIST": vert})
    v, detail = one(ap.fence, f)
    assert v == verdict and needle in detail, detail


@pytest.mark.parametrize("params,verdict,needle", [
    ({}, WARN, "BATT_FS_LOW_ACT = BATT_FS_CRT_ACT = 0 (ArduPilot's default)"),
    ({"BATT_MONITOR": 0.0}, FAIL, "BATT_MONITOR = 0: no battery monitor"),
    ({"BATT_FS_LOW_ACT": 2.0, "BATT_FS_CRT_ACT": 1.0, "BATT_CRT_VOLT": 9.6}, PASS, "low: RTL, critical: Land"),
    ({"BATT_FS_LOW_ACT": 2.0, "BATT_FS_CRT_ACT": 1.0}, WARN, "threshold"),
    ({"BATT_FS_LOW_ACT": 2.0, "BATT_FS_CRT_ACT": 5.0, "BATT_CRT_VOLT": 9.6}, WARN, "Terminate stops the motors"),
])
def test_battery_failsafe_on_ardupilot(params, verdict, needle):
    v, detail = one(ap.battery_failsafe, facts(params=params))
    assert v == verdict and needle in detail, detail


def test_battery_failsafe_on_px4():
    f = facts(flavour="px4", params=dict(PX4_DEFAULTS))
    assert one(ap.battery_failsafe, f)[0] == WARN
    f = facts(flavour="px4", params={**PX4_DEFAULTS, "COM_LOW_BAT_ACT": 3.0})
    assert one(ap.battery_failsafe, f) == (PASS, "COM_LOW_BAT_ACT = 3 (Return at critical, land at emergency), low at "
                                                 "15 %, critical at 7 %")


def test_streams():
    assert one(live.streams, facts()) == (PASS, "7 streams at the requested rates (GLOBAL_POSITION_INT 9.9 Hz)")
    short = facts(streams={**STREAMS, "GLOBAL_POSITION_INT": (10.0, 4.0)})
    assert one(live.streams, short) == (FAIL, "short of the requested rate: GLOBAL_POSITION_INT 4.0/10 Hz")
    optional = facts(streams={**STREAMS, "BATTERY_STATUS": (2.0, 0.0)})
    assert one(live.streams, optional)[0] == WARN
    fast = facts(streams={**STREAMS, "GPS_RAW_INT": (2.0, 10.0)})
    assert one(live.streams, fast)[0] == WARN and "another ground station" in one(live.streams, fast)[1]
    assert one(live.streams, facts(stream_error="no GLOBAL_POSITION_INT from system 3"))[0] == FAIL


def test_sensor():
    verdict, detail = one(live.sensor, facts())
    assert verdict == PASS and "16 readings at 5.3 Hz, 1..1.3" in detail
    assert one(live.sensor, facts(sensor=SensorFacts("NAMED_VALUE_FLOAT 'LIGHT'", [], 0, 3.0))) == \
        (FAIL, "no NAMED_VALUE_FLOAT 'LIGHT' in 3 s")
    assert one(live.sensor, facts(sensor=SensorFacts("x", [], 12, 3.0)))[0] == FAIL  # NaN only
    assert one(live.sensor, facts(sensor=SensorFacts("x", [2.0] * 15, 0, 3.0)))[1].startswith("x: constant 2")
    assert one(live.sensor, facts(sensor=SensorFacts("x", [1.0, 2.0], 0, 3.0)))[0] == WARN  # 0.7 Hz
    assert one(live.sensor, facts(sensor=SensorFacts("x", [1.0, 2.0] * 8, 3, 3.0)))[0] == WARN  # some NaN


@pytest.mark.parametrize("kw,verdict,needle", [
    ({}, PASS, "fix type 3, 12 satellites, HDOP 1.20"), ({"gps_fix": 1}, FAIL, "no 3D fix"),
    ({"satellites": 4}, FAIL, "fewer than health.min_satellites = 6"), ({"hdop": 3.1}, WARN, "HDOP above 2"),
    ({"hdop": 7.0}, FAIL, "HDOP above 5"), ({"hdop": None}, WARN, "HDOP not reported"),
])
def test_gps(kw, verdict, needle):
    v, detail = one(live.gps, facts(**kw))
    assert v == verdict and needle in detail, detail


def test_ekf_and_prearm():
    assert one(live.ekf, facts())[0] == PASS
    assert one(live.ekf, facts(ekf_flags=0x00A7)) == (FAIL, "EKF_STATUS_REPORT flags 0x00a7: no relative horizontal position, absolute horizontal position")
    assert one(live.ekf, facts(ekf_flags=0x03BF))[1].endswith("constant position mode (not using GPS)")
    assert one(live.ekf, facts(ekf_flags=None)) == (FAIL, "no EKF_STATUS_REPORT")
    assert one(live.ekf, facts(flavour="px4", ekf_flags=None)) == (FAIL, "no ESTIMATOR_STATUS")
    assert one(live.prearm, facts())[0] == PASS
    assert one(live.prearm, facts(prearm_ok=False, arming_text="PreArm: Need Position Estimate")) == \
        (FAIL, "pre-arm checks failing: PreArm: Need Position Estimate")
    assert one(live.prearm, facts(prearm_ok=None))[0] == WARN


def test_reference_distance_and_fence():
    assert one(live.reference, facts()) == (PASS, "20 m from the reference point (hard_limits.max_distance_m = 1000 m), "
                                                  "inside the fence")
    far = facts(lat_deg=REF.lat_deg + 0.5)
    verdict, detail = one(live.reference, far)
    assert verdict == FAIL and "55.6 km from the reference point" in detail and "max_distance_m = 1000 m" in detail
    outside = facts(lat_deg=REF.lat_deg + 200 / 111_195)  # inside the distance, outside the 150 m fence
    assert one(live.reference, outside)[1].startswith("outside the fence (circle)")
    assert one(live.reference, facts(reference=None))[0] == WARN
    assert one(live.reference, facts(lat_deg=0.0, lon_deg=0.0))[0] == FAIL


def test_ceiling():
    assert one(live.ceiling, facts()) == (PASS, "layer 20 m above home, under hard_limits.ceiling_m = 120 m")
    low = facts(cfg=base_config(reference=None, hard_limits={"ceiling_m": 15.0}))
    assert one(live.ceiling, low)[0] == FAIL and "above the ceiling" in one(live.ceiling, low)[1]
    close = facts(cfg=base_config(reference=None, layer={"spacing_m": 1.0}))
    assert one(live.ceiling, close)[0] == WARN and "not separation" in one(live.ceiling, close)[1]


def test_clock():
    assert one(live.clock, facts())[0] == PASS
    verdict, detail = one(live.clock, facts(clock_offset_s=5.0))
    assert verdict == FAIL and "+5.00 s off the autopilot's GPS time (tolerance 1 s)" in detail
    assert one(live.clock, facts(clock_offset_s=-1.5, clock_tolerance_s=2.0))[0] == PASS
    assert one(live.clock, facts(clock_offset_s=None))[0] == WARN


def test_bus_security_neighbours_and_duplicate_sysid():
    assert one(live.bus_security, facts())[0] == PASS
    assert one(live.bus_security, facts(bus=None))[0] == WARN
    insecure = BusFacts("s", False, "INSECURE bus (--insecure)")
    assert one(live.bus_security, facts(bus=insecure)) == (WARN, "INSECURE bus (--insecure)")
    too_open = BusFacts("s", True, "", keyring_problem="k/secrets/drone-3.key: secret key readable by group or others")
    assert one(live.bus_security, facts(bus=too_open))[0] == FAIL
    read_only = BusFacts("s", True, "signed: ...", keyring_warning="k/state is not writable by this user")
    assert one(live.bus_security, facts(bus=read_only)) == (WARN, "signed: ...; but k/state is not writable by this user")
    assert one(live.neighbours, facts()) == (PASS, "heard sysids 4 (state, status)")
    alone = BusFacts("s", True, "signed", window_s=5.0)
    assert one(live.neighbours, facts(bus=alone))[0] == WARN
    assert one(live.duplicate_sysid, facts()) == (PASS, "no other vehicle on the bus uses sysid 3")
    f = facts()
    own = BusFacts("s", True, "signed", own_heard=[(f.lat_deg + 3 / 111_195, f.lon_deg)])
    assert one(live.duplicate_sysid, facts(bus=own))[1].endswith("its own agent is running")
    twin = BusFacts("s", True, "signed", own_heard=[(f.lat_deg + 0.002, f.lon_deg)])
    verdict, detail = one(live.duplicate_sysid, facts(bus=twin))
    assert verdict == FAIL and "another vehicle on the bus uses sysid 3 (222 m from this vehicle)" in detail
    assert one(live.duplicate_sysid, facts(bus=BusFacts("s", True, "x", own_heard=[(None, None)])))[0] == FAIL


def test_mavlink_signing():
    assert one(live.mavlink_signing, facts())[0] == PASS
    unsigned_vehicle = facts(signing=SigningFacts("--signing-key k", False, 0, 40))
    assert one(live.mavlink_signing, unsigned_vehicle)[0] == FAIL
    assert one(live.mavlink_signing, facts(signing=SigningFacts("", True, 0, 40)))[1].endswith(
        "(the keyring holds one: set [link] signing_key or --signing-key)")
    assert one(live.mavlink_signing, facts(signing=SigningFacts()))[0] == WARN
    assert one(live.mavlink_signing, facts(signing=SigningFacts("k", False, 30, 2)))[0] == WARN


def test_without_a_vehicle_every_vehicle_check_fails_and_nothing_crashes():
    f = facts(heartbeat=False, flavour=None, params={}, streams={}, sensor=SensorFacts("x", [], 0, 0.0),
              ekf_flags=None, lat_deg=math.nan, lon_deg=math.nan, clock_offset_s=None)
    checks = {c.name: c.verdict for c in run_checks(f)}
    for name in ("heartbeat", "sysid", "armed", "setpoint_timeout", "fence", "battery_failsafe", "streams", "sensor",
                 "gps", "ekf", "prearm", "reference", "clock", "mavlink_signing"):
        assert checks[name] == FAIL, name
