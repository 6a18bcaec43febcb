"""Property tests of the wire decoders: only WireError ever escapes, valid messages round-trip,
every out-of-range field is refused, any envelope mutation is refused by the Verifier."""

from __future__ import annotations

import math
import sys

import msgspec
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from shiner_uav.bus.errors import WireError
from shiner_uav.bus.messages import (
    decode_ack,
    decode_command,
    decode_status,
    encode_message,
    make_ack,
    make_command,
    make_status,
)
from shiner_uav.bus.security import Rejected, Verifier
from shiner_uav.bus.wire import (
    DEFAULT_LIMITS,
    WIRE_VERSION,
    FlightState,
    StateMessage,
    decode_state,
    encode_state,
)
from shiner_uav.clock import FakeClock

from .secure_helpers import UNIX0, Swarm

SETTINGS = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
DECODERS = (lambda p: decode_state(p, 3), decode_status, decode_command, decode_ack)


def normal(lo: float, hi: float):
    """Floats a real sensor could produce: finite, normal or zero, in [lo, hi]."""
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False, allow_subnormal=False)


states = st.builds(
    StateMessage,
    version=st.just(WIRE_VERSION), sysid=st.just(3), seq=st.integers(0, 2**63 - 1),
    sent_time_s=normal(0.0, 2.0**32), north_m=normal(-7000.0, 7000.0), east_m=normal(-7000.0, 7000.0),
    down_m=normal(-2000.0, 2000.0), vn_mps=normal(-28.0, 28.0), ve_mps=normal(-28.0, 28.0),
    vd_mps=normal(-28.0, 28.0), sensor=st.none() | normal(-1e6, 1e6),
    flight_state=st.sampled_from(FlightState), frame_id=st.integers(0, 2**32 - 1),
)

leaf = (st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.floats() | st.text(max_size=40)
        | st.binary(max_size=40))
any_value = st.recursive(leaf, lambda inner: st.lists(inner, max_size=30), max_leaves=60)
field_value = leaf | st.lists(st.integers(0, 300) | st.floats(), max_size=5)


def only_wire_errors(payload: bytes) -> None:
    for decode in DECODERS:
        try:
            decode(payload)
        except WireError as exc:
            assert exc.reason in ("malformed", "oversized", "version", "non_finite", "implausible",
                                  "sysid_mismatch", "kind_mismatch")


@SETTINGS
@given(st.binary(max_size=400))
def test_random_bytes_raise_only_wire_errors(payload):
    only_wire_errors(payload)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(any_value)
def test_random_msgpack_values_raise_only_wire_errors(value):
    only_wire_errors(msgspec.msgpack.encode(value))


@SETTINGS
@given(st.lists(field_value, min_size=12, max_size=25), st.sampled_from([WIRE_VERSION, 1, 3]))
def test_arrays_of_about_the_right_shape_raise_only_wire_errors(fields, version):
    only_wire_errors(msgspec.msgpack.encode([version, *fields]))


@SETTINGS
@given(states)
def test_valid_states_round_trip(msg):
    if math.hypot(msg.north_m, msg.east_m) > DEFAULT_LIMITS.max_range_m:
        return
    assert decode_state(encode_state(msg), 3) == msg


@SETTINGS
@given(states, st.sampled_from(["north_m", "east_m", "down_m", "vn_mps", "ve_mps", "vd_mps", "sensor",
                                "sent_time_s"]),
       st.sampled_from([1e308, -1e308, 5e-324, -1e-310, 2e6, -3e4, 1e5, math.nan, math.inf]))
def test_out_of_range_fields_are_refused(msg, field, value):
    bad = msgspec.structs.replace(msg, **{field: value})
    limits = {"north_m": 10_000, "east_m": 10_000, "down_m": 2_000, "vn_mps": 50, "ve_mps": 50, "vd_mps": 50,
              "sensor": 1e6, "sent_time_s": 2.0**32}[field]
    in_range = (math.isfinite(value) and (value == 0 or abs(value) >= sys.float_info.min)
                and abs(value) <= limits and not (field == "sent_time_s" and value < 0))
    try:
        decode_state(encode_state(bad), 3)
    except WireError as exc:
        assert exc.reason in ("implausible", "non_finite")
        return
    assert in_range  # accepted only if the value was physical after all


@SETTINGS
@given(states, st.integers(0, 12), st.integers(0, 255))
def test_mutated_state_bytes_are_either_valid_or_refused(msg, position, byte):
    payload = bytearray(encode_state(msg))
    payload[position % len(payload)] = byte
    try:
        out = decode_state(bytes(payload), 3)
    except WireError:
        return
    for name in ("north_m", "east_m", "down_m", "vn_mps", "ve_mps", "vd_mps", "sent_time_s"):
        value = getattr(out, name)
        assert math.isfinite(value) and (value == 0 or abs(value) >= sys.float_info.min)


@SETTINGS
@given(st.integers(1, 2**53), st.sampled_from(["go", "hold", "resume", "land", "rtl"]),
       st.none() | st.lists(st.integers(1, 255), min_size=1, max_size=255),
       st.booleans(), st.text(max_size=200))
def test_valid_commands_and_acks_round_trip(cmd_id, kind, targets, accepted, detail):
    ref = (47.0, 8.0, 500.0) if kind == "go" else None
    cmd = make_command(cmd_id, kind, UNIX0, targets, ref)
    assert decode_command(encode_message(cmd), kind) == cmd
    ack = make_ack(9, cmd, accepted, detail, "swarming", UNIX0)
    assert decode_ack(encode_message(ack), 9) == ack


@SETTINGS
@given(st.integers(0, 100), normal(-90, 90), normal(-180, 180), st.integers(0, 8), normal(0, 1e6))
def test_valid_statuses_round_trip(battery, lat, lon, fix, age):
    msg = make_status(3, 1, UNIX0, "swarming", FlightState.SWARMING, battery_pct=battery, lat_deg=lat,
                      lon_deg=lon, gps_fix=fix, failsafe_age_s=age)
    assert decode_status(encode_message(msg), 3) == msg


_clock = FakeClock(10.0)
_swarm = Swarm("prop", [2], _clock)
_signer = _swarm.signer(2)


@SETTINGS
@given(st.integers(0, 400), st.integers(1, 255), st.binary(max_size=8))
def test_any_change_to_a_signed_envelope_is_refused(position, xor, extra):
    key = "shiner/prop/state/2"
    good = _signer.sign(key, encode_state(StateMessage(WIRE_VERSION, 2, 1, UNIX0, 1.0, 2.0, -3.0, 0.0, 0.0, 0.0,
                                                       None, FlightState.READY)))
    v = Verifier("prop", _swarm.roster, verify_rate_hz=1e6, verify_burst=1e6)
    bad = bytearray(good)
    bad[position % len(bad)] ^= xor
    for payload in (bytes(bad), good + extra if extra else bytes(bad), good[: position % len(good)]):
        try:
            v.verify(key, payload, _clock.now(), UNIX0 + _clock.now())
        except Rejected as exc:
            assert exc.reason in ("malformed", "unsigned", "bad_signature", "early", "late", "oversized")
        else:
            raise AssertionError("a changed envelope verified")
    assert v.verify(key, good, _clock.now(), UNIX0 + _clock.now())


_any_float = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from(
    [0.0, -0.0, 5e-324, -2.2e-310, 1e308, 10_000.0, -10_000.0, 50.0, 2.0**32, 1.7e9]))


@settings(max_examples=2000, deadline=None)
@given(sysid=st.one_of(st.integers(-2, 300), st.booleans()), seq=st.integers(-1, 2**64),
       fields=st.lists(_any_float, min_size=8, max_size=8), sensor_none=st.booleans(),
       frame_id=st.integers(-1, 2**33))
def test_the_fast_range_check_never_accepts_what_the_field_checks_refuse(sysid, seq, fields, sensor_none, frame_id):
    from shiner_uav.bus.wire import DEFAULT_LIMITS, _check_state_fields, _state_in_range

    t, n, e, d, vn, ve, vd, sensor = fields
    msg = StateMessage(WIRE_VERSION, sysid, seq, t, n, e, d, vn, ve, vd, None if sensor_none else sensor,
                       FlightState.SWARMING, frame_id)
    if _state_in_range(msg, DEFAULT_LIMITS):
        _check_state_fields(msg, DEFAULT_LIMITS)  # must not raise


def test_the_fast_range_check_accepts_ordinary_states():
    from shiner_uav.bus.wire import _state_in_range

    msg = StateMessage(WIRE_VERSION, 3, 10, 1.8e9, 12.5, -40.0, -20.0, 1.0, -0.5, 0.0, 3.2, FlightState.SWARMING)
    assert _state_in_range(msg, DEFAULT_LIMITS)
    hovering = StateMessage(WIRE_VERSION, 3, 10, 1.8e9, 0.0, 0.0, -20.0, 0.0, 0.0, 0.0, None, FlightState.READY)
    assert _state_in_range(hovering, DEFAULT_LIMITS)
