"""Wire format: round trip, compactness, every rejection reason, key expressions."""

from __future__ import annotations

import math
import subprocess
import sys

import msgspec
import pytest

from shiner_uav.bus.wire import (
    MAX_PAYLOAD_BYTES,
    WIRE_VERSION,
    FlightState,
    StateMessage,
    WireError,
    WireLimits,
    decode_state,
    encode_state,
    frame_id_of,
    state_key,
    state_wildcard,
    sysid_from_key,
    validate_swarm,
)

NOW = 1_800_000_000.0


def make(**changes) -> StateMessage:
    base = dict(
        version=WIRE_VERSION, sysid=3, seq=7, sent_time_s=NOW, north_m=12.5, east_m=-3.25,
        down_m=-20.0, vn_mps=1.0, ve_mps=0.5, vd_mps=-0.1, sensor=0.42,
        flight_state=FlightState.SWARMING,
    )
    base.update(changes)
    return StateMessage(**base)


def reason_of(payload: bytes, key_sysid: int = 3, now: float = NOW, limits=WireLimits()) -> str:
    with pytest.raises(WireError) as info:
        decode_state(payload, key_sysid, now, limits)
    return info.value.reason


def test_round_trip_is_exact_and_compact():
    msg = make()
    payload = encode_state(msg)
    assert decode_state(payload, 3, NOW, WireLimits()) == msg
    assert len(payload) < 90 < MAX_PAYLOAD_BYTES
    assert decode_state(encode_state(make(sensor=None)), 3, NOW).sensor is None


def test_every_flight_state_round_trips():
    for state in FlightState:
        assert decode_state(encode_state(make(flight_state=state)), 3, NOW).flight_state is state


def test_garbage_bytes_are_malformed():
    for junk in (b"", b"\x00", b"\xff\xfe garbage", b"hello world", msgspec.msgpack.encode({"a": 1})):
        assert reason_of(junk) == "malformed"


def test_wrong_types_and_short_arrays_are_malformed():
    fields = list(msgspec.msgpack.decode(encode_state(make())))
    assert reason_of(msgspec.msgpack.encode(fields[:5])) == "malformed"
    bad = list(fields)
    bad[4] = "north"
    assert reason_of(msgspec.msgpack.encode(bad)) == "malformed"
    bad = list(fields)
    bad[11] = 99  # not a FlightState
    assert reason_of(msgspec.msgpack.encode(bad)) == "malformed"


def test_oversized_payload_is_rejected_before_decoding():
    assert reason_of(encode_state(make()) + b"\x00" * MAX_PAYLOAD_BYTES) == "oversized"


def test_other_version_is_rejected():
    assert reason_of(encode_state(make(version=WIRE_VERSION + 1))) == "version"
    # a future layout that no longer fits this version's fields is still "version"
    assert reason_of(msgspec.msgpack.encode([WIRE_VERSION + 1, "new", "layout"])) == "version"


@pytest.mark.parametrize("field", ["sent_time_s", "north_m", "east_m", "down_m", "vn_mps", "ve_mps", "vd_mps", "sensor"])
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_fields_are_rejected(field, value):
    assert reason_of(encode_state(make(**{field: value}))) == "non_finite"


@pytest.mark.parametrize(
    "changes",
    [
        dict(north_m=10_001.0),
        dict(north_m=8_000.0, east_m=8_000.0),
        dict(down_m=-2_500.0),
        dict(vn_mps=40.0, ve_mps=40.0),
        dict(sent_time_s=-1.0),  # before 1970
        dict(sent_time_s=5e9),  # after 2106
        dict(sensor=1e308),
        dict(sensor=-2e6),
        dict(north_m=5e-324),  # subnormal
        dict(east_m=-2.2e-310),
        dict(vd_mps=1e-320),
        dict(north_m=10_001.0, east_m=0.0),
        dict(vn_mps=51.0),
        dict(frame_id=2**32),
        dict(seq=-1),
        dict(sysid=0),
        dict(sysid=300),
    ],
)
def test_implausible_values_are_rejected(changes):
    key_sysid = changes.get("sysid", 3)
    assert reason_of(encode_state(make(**changes)), key_sysid=key_sysid) == "implausible"


def test_send_time_window_is_optional_and_absolute_only_when_asked():
    # by default the receiver's unix clock is not a reason to refuse (the table checks per sender)
    assert decode_state(encode_state(make(sent_time_s=NOW + 3600)), 3, NOW).sent_time_s == NOW + 3600
    assert decode_state(encode_state(make(sent_time_s=1.0)), 3, NOW).sent_time_s == 1.0
    windowed = WireLimits(max_future_s=2.0, max_past_s=30.0)
    assert reason_of(encode_state(make(sent_time_s=NOW + 10.0)), limits=windowed) == "implausible"
    assert reason_of(encode_state(make(sent_time_s=NOW - 100.0)), limits=windowed) == "implausible"


def test_arrays_of_the_wrong_length_are_rejected():
    fields = list(msgspec.msgpack.decode(encode_state(make())))
    assert reason_of(msgspec.msgpack.encode(fields + [0])) == "malformed"  # an extra trailing element
    assert reason_of(msgspec.msgpack.encode(fields + [None, None])) == "malformed"
    assert reason_of(msgspec.msgpack.encode(fields[:-1])) == "malformed"  # frame_id missing
    # a version 1 message (12 fields) is a version error, not a short v2 one
    assert reason_of(msgspec.msgpack.encode([1] + fields[1:-1])) == "version"


def test_zero_and_none_are_fine_and_frame_id_round_trips():
    msg = make(north_m=0.0, east_m=-0.0, vn_mps=0.0, sensor=None, frame_id=frame_id_of(47.39, 8.54, 488.0))
    assert decode_state(encode_state(msg), 3) == msg
    assert frame_id_of(47.39, 8.54, 488.0) != frame_id_of(47.39, 8.5400001, 488.0)
    assert frame_id_of(47.39, 8.54, 488.0) == frame_id_of(47.39000000001, 8.54, 488.0)


def test_limits_are_configurable():
    tight = WireLimits(max_range_m=10.0)
    assert reason_of(encode_state(make()), limits=tight) == "implausible"
    with pytest.raises(ValueError, match="max_speed_mps"):
        WireLimits(max_speed_mps=-1.0)


def test_sysid_differing_from_key_is_rejected():
    assert reason_of(encode_state(make(sysid=4)), key_sysid=3) == "sysid_mismatch"


def test_keys():
    assert state_key("alpha", 3) == "shiner/alpha/state/3"
    assert state_wildcard("alpha") == "shiner/alpha/state/*"
    assert sysid_from_key("shiner/alpha/state/17") == 17
    assert sysid_from_key("shiner/alpha/state/17", swarm="alpha") == 17
    for bad in ["shiner/alpha/state/0", "shiner/alpha/state/256", "shiner/alpha/state/03",
                "shiner/alpha/state/x", "shiner/alpha/state/", "shiner/alpha/pose/3",
                "other/alpha/state/3", "shiner/alpha/state/3/extra", "shiner//state/3", ""]:
        with pytest.raises(WireError) as info:
            sysid_from_key(bad)
        assert info.value.reason == "bad_key"
    with pytest.raises(WireError):
        sysid_from_key("shiner/beta/state/3", swarm="alpha")


@pytest.mark.parametrize("name", ["", "a/b", "a*", "$x", "a#", "what?", "a b", "tab\t"])
def test_bad_swarm_names_are_refused(name):
    with pytest.raises(ValueError, match="invalid swarm name"):
        state_key(name, 1)
    with pytest.raises(ValueError, match="invalid swarm name"):
        validate_swarm(name)


def test_bad_sysid_is_refused_for_own_key():
    for sysid in (0, 256, True, 1.5):
        with pytest.raises(ValueError, match="invalid sysid"):
            state_key("alpha", sysid)


def test_wire_and_table_import_neither_zenoh_nor_asyncio():
    code = (
        "import sys, shiner_uav.bus.wire, shiner_uav.bus.neighbours, shiner_uav.bus.memory, shiner_uav.bus;"
        "bad=[m for m in ('zenoh','asyncio','socket') if m in sys.modules];"
        "print(bad); sys.exit(1 if bad else 0)"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=30)
    assert result.returncode == 0, result.stdout + result.stderr
