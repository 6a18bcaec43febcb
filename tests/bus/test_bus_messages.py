"""Status, command and ack messages: round trips, every field checked, exact lengths, clean text."""

from __future__ import annotations

import msgspec
import pytest

from shiner_uav.bus.errors import WireError
from shiner_uav.bus.messages import (
    MAX_CMD_ID,
    CommandAck,
    StatusMessage,
    SwarmCommand,
    decode_ack,
    decode_command,
    decode_status,
    encode_message,
    make_ack,
    make_command,
    make_status,
)
from shiner_uav.bus.wire import WIRE_VERSION, FlightState

NOW = 1_800_000_000.0


def status(**changes) -> StatusMessage:
    base = dict(mode="GUIDED", armed=True, lat_deg=47.397742, lon_deg=8.545594, alt_amsl_m=508.2,
                relative_alt_m=20.1, battery_pct=76, battery_v=15.8, gps_fix=3, satellites=14, neighbours=9,
                failsafe="no_neighbours", failsafe_age_s=12.5, clock_offset_s=-5.02, last_cmd_id=12345,
                uptime_s=321.0, rejected=17, frame_id=123456789)
    base.update(changes)
    return make_status(3, 42, NOW, "swarming", FlightState.SWARMING, **base)


def reason(fn, *args) -> str:
    with pytest.raises(WireError) as info:
        fn(*args)
    return info.value.reason


def test_status_round_trips_and_is_small():
    msg = status()
    payload = encode_message(msg)
    assert decode_status(payload, 3) == msg
    assert len(payload) < 200
    unknown = make_status(3, 0, NOW, "connecting", FlightState.GROUND)
    assert decode_status(encode_message(unknown), 3).lat_deg is None


@pytest.mark.parametrize("changes", [
    dict(lat_deg=91.0), dict(lon_deg=-180.5), dict(alt_amsl_m=20_000.0), dict(battery_pct=101),
    dict(battery_v=-1.0), dict(gps_fix=9), dict(satellites=300), dict(neighbours=256), dict(uptime_s=-1.0),
    dict(failsafe="NO SPACES"), dict(mode="GUIDED\x1b[2J"), dict(mode="x" * 25), dict(clock_offset_s=1e300),
    dict(lat_deg=None), dict(relative_alt_m=5e-324), dict(failsafe_age_s=float("nan")),
])
def test_status_fields_out_of_range_are_refused(changes):
    with pytest.raises(ValueError):
        status(**changes)
    base = msgspec.structs.asdict(status())
    base.update(changes)
    payload = encode_message(StatusMessage(**base))
    assert reason(decode_status, payload, 3) in ("implausible", "non_finite")


def test_status_on_another_sysids_key_and_wrong_lengths():
    payload = encode_message(status())
    assert reason(decode_status, payload, 4) == "sysid_mismatch"
    fields = msgspec.msgpack.decode(payload)
    assert reason(decode_status, msgspec.msgpack.encode(fields + [1])) == "malformed"
    assert reason(decode_status, msgspec.msgpack.encode(fields[:-1])) == "malformed"
    assert reason(decode_status, msgspec.msgpack.encode([WIRE_VERSION + 1, *fields[1:]])) == "version"
    assert reason(decode_status, b"\x00" * 1000) == "oversized"


def test_command_round_trips_with_targets_and_reference():
    cmd = make_command(7, "go", NOW, targets=[5, 3, 3, 4], reference=(47.1, 8.2, 450.0))
    assert cmd.targets == (3, 4, 5)
    back = decode_command(encode_message(cmd), "go")
    assert back == cmd and back.targets_sysid(4) and not back.targets_sysid(6)
    everyone = make_command(8, "land", NOW)
    assert decode_command(encode_message(everyone), "land").targets_sysid(200)
    assert len(encode_message(make_command(9, "hold", NOW, targets=range(1, 256)))) < 1536


@pytest.mark.parametrize("cmd", [
    SwarmCommand(WIRE_VERSION, 0, "go", None, None, NOW),  # cmd_id 0
    SwarmCommand(WIRE_VERSION, MAX_CMD_ID + 1, "go", None, None, NOW),
    SwarmCommand(WIRE_VERSION, 1, "explode", None, None, NOW),
    SwarmCommand(WIRE_VERSION, 1, "land", None, (47.0, 8.0, 400.0), NOW),  # a reference only with go
    SwarmCommand(WIRE_VERSION, 1, "go", None, (95.0, 8.0, 400.0), NOW),
    SwarmCommand(WIRE_VERSION, 1, "go", (), None, NOW),
    SwarmCommand(WIRE_VERSION, 1, "go", (3, 2), None, NOW),  # unsorted
    SwarmCommand(WIRE_VERSION, 1, "go", (2, 2), None, NOW),  # duplicate
    SwarmCommand(WIRE_VERSION, 1, "go", (0,), None, NOW),
    SwarmCommand(WIRE_VERSION, 1, "go", None, None, -5.0),
])
def test_bad_commands_are_refused(cmd):
    assert reason(decode_command, encode_message(cmd)) in ("implausible", "non_finite")


def test_command_kind_must_match_its_key_and_arrays_their_length():
    payload = encode_message(make_command(5, "go", NOW))
    assert reason(decode_command, payload, "land") == "kind_mismatch"
    fields = msgspec.msgpack.decode(payload)
    assert reason(decode_command, msgspec.msgpack.encode(fields + [0])) == "malformed"
    bad_ref = list(fields)
    bad_ref[4] = [47.0, 8.0, 400.0, 1.0]
    assert reason(decode_command, msgspec.msgpack.encode(bad_ref)) == "malformed"
    with pytest.raises(ValueError, match="reference"):
        make_command(5, "go", NOW, reference=(1.0, 2.0))


def test_ack_round_trips_and_its_detail_is_made_printable():
    cmd = make_command(77, "hold", NOW)
    ack = make_ack(3, cmd, False, "refused: \x1b[31mnot flying\x07" + "x" * 300, "waiting_healthy", NOW)
    assert "\x1b" not in ack.detail and len(ack.detail) == 120
    assert decode_ack(encode_message(ack), 3) == ack
    assert reason(decode_ack, encode_message(ack), 2) == "sysid_mismatch"
    raw = CommandAck(WIRE_VERSION, 3, 77, "hold", True, "ok\n", "hold", NOW)
    assert reason(decode_ack, encode_message(raw)) == "implausible"
    raw = CommandAck(WIRE_VERSION, 3, 77, "hold", True, "ok", "Hold Phase", NOW)
    assert reason(decode_ack, encode_message(raw)) == "implausible"


def test_garbage_is_malformed_never_another_error():
    for junk in (b"", b"\xc1", b"\x93\x01\x02", msgspec.msgpack.encode({"a": 1}), b"\xdc\x00\x18" + b"\x00" * 24):
        for fn in (decode_status, decode_command, decode_ack):
            assert reason(fn, junk) in ("malformed", "version")
