"""Property-based tests (hypothesis): extreme parameters, and hostile bytes on the receive path.

1. Every parameter set over the wire to an extreme value of every MAVLink type: out-of-range
   values are refused (the old value stays), nothing the vehicle sends fails to encode, the
   streams go on, the physics stays finite, and the vehicle still flies (at once if the new
   values allow it, and after the operator puts the defaults back).
2. Random and mutated MAVLink (garbage, truncated, bit flips, bad CRCs, valid frames with
   hostile fields) fed to a link's receive path: nothing raises, everything is counted.
"""

from __future__ import annotations

import math
import struct
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mock_vehicle import fuzz, wire
from mock_vehicle.autopilot import REBOOT_SILENT_S
from mock_vehicle import params as P
from mock_vehicle.server import Endpoint, Server, ServerConfig
from tests.mock_vehicle.harness import FAST_BOOT, Harness

FLT_MAX = 3.4028234663852886e38
EXTREMES = [0.0, -0.0, 1.0, -1.0, 0.5, math.nan, math.inf, -math.inf, FLT_MAX, -FLT_MAX, 1e-45, 127.0, 128.0, 255.0,
            256.0, -129.0, 32767.0, 32768.0, 65535.0, 65536.0, -32769.0, 2.0 ** 31, -(2.0 ** 31) - 256, 2.0 ** 32, 1e20]
PARAM_TYPES = list(range(1, 11))
value = st.one_of(st.sampled_from(EXTREMES), st.floats(width=32))


def _encode_all(h: Harness, mav: mavlink.MAVLink) -> int:
    """Pack everything the vehicle sent (as the transport does); returns how many needed clamping."""
    clamped = 0
    for _, msg in h.out:
        _, n = wire.pack(msg, mav)  # EncodeError would fail the test
        clamped += bool(n)
    h.clear()
    return clamped


def _fly(h: Harness, alt_m: float, seconds: float) -> bool:
    h.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4) if h.ap.flavour.name == "ardupilot" else None
    if h.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) != 0:
        return False
    if h.ap.flavour.name == "ardupilot":
        ok = h.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m) == 0
    else:
        ok = h.command(mavlink.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7) == 0
    if not ok:
        return False
    h.run(seconds)
    return True


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
def test_every_parameter_at_extreme_values_keeps_the_vehicle_streaming_and_flying(flavour: str):
    table = P.PX4 if flavour == "px4" else P.ARDUPILOT
    names = [n for n in table if n not in ("SYSID_THISMAV", "MAV_SYS_ID")]

    @settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True, database=None)
    @given(st.fixed_dictionaries({n: st.tuples(value, st.sampled_from(PARAM_TYPES)) for n in names}))
    def check(values: dict[str, tuple[float, int]]) -> None:
        h = Harness(flavour=flavour)
        h.stream()
        mav = mavlink.MAVLink(None, h.sysid, 1)
        for name, (v, ptype) in values.items():
            replies = h.send(mavlink.MAVLink_param_set_message(h.sysid, 1, name.encode(), v, ptype))
            assert replies and replies[-1].param_id == name  # accepted (broadcast) or refused (old value back)
        for name, spec in table.items():  # whatever was stored is in range
            stored = h.ap.params[name]
            assert math.isfinite(stored) and spec.low <= stored <= spec.high, (name, stored)
        h.run(2.0)
        assert len(h.messages("GLOBAL_POSITION_INT")) >= 8  # still streaming at the asked 5 Hz
        _encode_all(h, mav)
        if _fly(h, 5.0, 8.0):
            assert all(math.isfinite(x) for x in h.ned() + h.ap.body.velocity_ned_mps)
            assert h.alt_m() > 0.05 or h.ap.landed
        _encode_all(h, mav)
        # the operator puts the defaults back and reboots (a battery failsafe latches until then): it flies as new
        h.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)
        h.run(5.0)
        store = P.ParamStore(table, bytewise=flavour == "px4")
        store.set("MOCK_BOOT_SCALE", FAST_BOOT)  # the defaults, but the quick boot of the tests
        for name in names:
            h.send(mavlink.MAVLink_param_set_message(h.sysid, 1, name.encode(), store.wire_value(name), store.type_of(name)))
        assert h.command(mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1) == 0
        h.run(REBOOT_SILENT_S + 0.05)
        assert h.run_until(lambda: h.ap.estimator.using_gps and h.ap.home_ned is not None, 10)
        assert _fly(h, 5.0, 15.0)
        assert h.alt_m() > (3.0 if flavour == "ardupilot" else 1.5)  # home carries the GPS error of the boot
        _encode_all(h, mav)

    check()


def _valid_frame(draw: st.DrawFn, mav: mavlink.MAVLink) -> bytes:
    cls = fuzz.message_class(draw(st.sampled_from(fuzz.MESSAGES)))
    values = {}
    for name, ftype, length in wire.fields(cls):
        if ftype == "char":
            values[name] = draw(st.binary(max_size=length))
        elif ftype in ("float", "double"):
            scalar = st.floats(width=32 if ftype == "float" else 64)
            values[name] = draw(st.lists(scalar, min_size=length, max_size=length)) if length else draw(scalar)
        else:
            low, high = wire.INT_RANGES[ftype]
            scalar = st.one_of(st.sampled_from([low, high, 0, 1]), st.integers(low, high))
            values[name] = draw(st.lists(scalar, min_size=length, max_size=length)) if length else draw(scalar)
    if "target_system" in values and draw(st.booleans()):
        values["target_system"] = 1
        values["target_component"] = 1 if "target_component" in values else None
        values = {k: v for k, v in values.items() if v is not None}
    return bytes(cls(**values).pack(mav))


@st.composite
def datagrams(draw: st.DrawFn) -> bytes:
    kind = draw(st.sampled_from(["garbage", "valid", "truncated", "bitflip", "bad_crc", "concatenated"]))
    if kind == "garbage":
        return draw(st.binary(min_size=1, max_size=300))
    mav = mavlink.MAVLink(None, draw(st.integers(1, 255)), draw(st.integers(0, 255)))
    buf = bytearray(_valid_frame(draw, mav))
    if kind == "truncated":
        return bytes(buf[: draw(st.integers(1, len(buf) - 1))])
    if kind == "bitflip":
        i = draw(st.integers(0, len(buf) - 1))
        buf[i] ^= 1 << draw(st.integers(0, 7))
    elif kind == "bad_crc":
        buf[-1] ^= 0xFF
    elif kind == "concatenated":
        buf += _valid_frame(draw, mav)
    return bytes(buf)


@pytest.fixture(scope="module")
def host():
    """One vehicle of a Server that is never started (no sockets): its link's receive path."""
    server = Server(ServerConfig(endpoints=[Endpoint("udpin", "127.0.0.1", 15499)], params={"MOCK_BOOT_SCALE": 0.01}))
    end = time.monotonic() + 0.6
    while time.monotonic() < end:
        server.tick(time.monotonic())
        time.sleep(0.02)
    assert server.hosts[0].autopilot.estimator.using_gps
    return server.hosts[0]


ACCOUNTED = ("bad_data", "truncated", "unknown_msgid", "unsigned", "bad_signature", "replay", "old_timestamp",
             "no_signing_streams", "messages_in", "booting")


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
          derandomize=True, database=None)
@given(st.lists(datagrams(), min_size=1, max_size=8))
def test_hostile_datagrams_on_the_receive_path_never_raise_and_are_counted(host, batch: list[bytes]):
    link, ap = host.links[0], host.autopilot
    for data in batch:
        before = sum({**host.counters, **ap.counters, **host.signing.counters}.get(k, 0) for k in ACCOUNTED)
        link.feed(data, stream=False, addr=("127.0.0.1", 40000))
        after = sum({**host.counters, **ap.counters, **host.signing.counters}.get(k, 0) for k in ACCOUNTED)
        assert after > before, data  # every datagram left a trace in some counter
    host.server.tick(time.monotonic())
    assert host.counters["handler_errors"] == 0 and host.counters["encode_errors"] == 0
    out = ap.tick(time.monotonic() + 1.0)  # still ticking and talking
    assert all(wire.pack(m, link.tx) for _, m in out)


def test_param_wire_values_never_break_px4_bytewise_encoding():
    """PX4 packs integers bytewise: an INT32 parameter set as REAL32 to 2^31+ is refused, the list still encodes."""
    h = Harness(flavour="px4")
    wire_big = struct.unpack("<f", struct.pack("<f", 2.0 ** 31 + 4096))[0]
    reply = h.send(mavlink.MAVLink_param_set_message(1, 1, b"COM_OBL_RC_ACT", wire_big, mavlink.MAV_PARAM_TYPE_REAL32))
    assert reply[0].param_id == "COM_OBL_RC_ACT" and h.ap.params["COM_OBL_RC_ACT"] == 0
    values = h.send(mavlink.MAVLink_param_request_list_message(1, 1))
    assert len(values) == len(P.PX4)
    mav = mavlink.MAVLink(None, 1, 1)
    assert all(wire.pack(v, mav)[1] == 0 for v in values)
