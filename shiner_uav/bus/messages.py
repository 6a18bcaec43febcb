"""The ground-side messages of the wire family: status, swarm commands, acknowledgements.

Same conventions as `shiner_uav.bus.wire` (msgpack arrays, first element WIRE_VERSION,
every field checked against its physical range on decode, exact array lengths, a
WireError with a machine-readable reason for every rejection). Units in the names; unix
times in seconds; lat/lon in degrees (WGS84), altitudes in metres.

StatusMessage (1 Hz on ``status/<sysid>``, ~190 bytes): ``[version, sysid, seq,
sent_time_s, phase, flight_state, mode, armed, lat_deg, lon_deg, alt_amsl_m,
relative_alt_m, battery_pct, battery_v, gps_fix, satellites, neighbours, failsafe,
failsafe_age_s, clock_offset_s, last_cmd_id, uptime_s, rejected, frame_id]``.
`failsafe` is the last failsafe's kind ("" for none) and `failsafe_age_s` how long ago it
was, on the sender's monotonic clock (no clock offset can distort it); `clock_offset_s` is
the companion's unix clock minus the autopilot's GPS time (SYSTEM_TIME), None when unknown;
`rejected` counts the payloads this drone's bus refused (signature, replay, range).

SwarmCommand (on ``cmd/<kind>``): ``[version, cmd_id, kind, targets, reference,
sent_time_s]``. `targets` None means every vehicle, else a sorted tuple of distinct sysids;
`reference` is (lat_deg, lon_deg, alt_amsl_m) of the swarm reference point, allowed only
with ``go`` (decided: any other kind carrying one is refused, so a reference never moves
under a flying swarm by a hold or a land). A `cmd_id` is chosen by the operator session
(random, 1..2^53, the same on every retransmission of one command).

CommandAck (on ``ack/<sysid>``): ``[version, sysid, cmd_id, kind, accepted, detail, phase,
sent_time_s]``.
"""

from __future__ import annotations

import re

import msgspec

from shiner_uav.bus.checks import (
    check_float,
    check_int,
    check_optional_float,
    check_size,
    check_text,
    decode_exact,
)
from shiner_uav.bus.errors import WireError
from shiner_uav.bus.keyexpr import COMMAND_KINDS, MAX_SYSID, MIN_SYSID
from shiner_uav.bus.wire import MAX_SEQ, MAX_UNIX_S, MIN_UNIX_S, WIRE_VERSION, FlightState

MAX_STATUS_BYTES = 384
MAX_COMMAND_BYTES = 1536  # 255 targets of 2 bytes each, plus the rest
MAX_ACK_BYTES = 320
MAX_CMD_ID = 2**53
MAX_DETAIL_LEN = 120
MAX_MODE_LEN = 24

PHASE_PATTERN = re.compile(r"[a-z][a-z0-9_]{0,31}")
FAILSAFE_PATTERN = re.compile(r"([a-z][a-z0-9_]{0,39})?")

LAT_RANGE = (-90.0, 90.0)
LON_RANGE = (-180.0, 180.0)
ALT_AMSL_RANGE = (-500.0, 10_000.0)  # the Dead Sea shore to well above any multirotor
REL_ALT_RANGE = (-1_000.0, 10_000.0)
BATTERY_V_RANGE = (0.0, 100.0)  # up to 24S packs
CLOCK_OFFSET_RANGE = (-MAX_UNIX_S, MAX_UNIX_S)
AGE_RANGE = (0.0, 1e9)


class StatusMessage(msgspec.Struct, array_like=True, frozen=True, forbid_unknown_fields=True):
    """One drone's 1 Hz status for the operator (see the module docstring for the fields)."""

    version: int
    sysid: int
    seq: int
    sent_time_s: float
    phase: str
    flight_state: FlightState
    mode: str
    armed: bool
    lat_deg: float | None
    lon_deg: float | None
    alt_amsl_m: float | None
    relative_alt_m: float | None
    battery_pct: int | None
    battery_v: float | None
    gps_fix: int
    satellites: int
    neighbours: int
    failsafe: str
    failsafe_age_s: float | None
    clock_offset_s: float | None
    last_cmd_id: int
    uptime_s: float
    rejected: int
    frame_id: int


class SwarmCommand(msgspec.Struct, array_like=True, frozen=True, forbid_unknown_fields=True):
    """An operator's command to the swarm (see the module docstring)."""

    version: int
    cmd_id: int
    kind: str
    targets: tuple[int, ...] | None
    reference: tuple[float, float, float] | None
    sent_time_s: float

    def targets_sysid(self, sysid: int) -> bool:
        """Whether vehicle `sysid` is addressed by this command."""
        return self.targets is None or sysid in self.targets


class CommandAck(msgspec.Struct, array_like=True, frozen=True, forbid_unknown_fields=True):
    """One vehicle's answer to one command: accepted or not, why, and its phase after it."""

    version: int
    sysid: int
    cmd_id: int
    kind: str
    accepted: bool
    detail: str
    phase: str
    sent_time_s: float


_encoder = msgspec.msgpack.Encoder()
_status_decoder = msgspec.msgpack.Decoder(StatusMessage)
_command_decoder = msgspec.msgpack.Decoder(SwarmCommand)
_ack_decoder = msgspec.msgpack.Decoder(CommandAck)


def encode_message(msg: StatusMessage | SwarmCommand | CommandAck) -> bytes:
    """The msgpack bytes of a status, command or ack (validated by the receiver)."""
    return _encoder.encode(msg)


def _check_time(msg) -> None:
    check_float("sent_time_s", msg.sent_time_s, MIN_UNIX_S, MAX_UNIX_S)


def _sysid_on_key(sysid: int, key_sysid: int | None) -> None:
    if key_sysid is not None and sysid != key_sysid:
        raise WireError("sysid_mismatch", f"message sysid {sysid} on key sysid {key_sysid}")


def validate_status(msg: StatusMessage) -> None:
    """Every field of a status against its physical range."""
    check_int("sysid", msg.sysid, MIN_SYSID, MAX_SYSID)
    check_int("seq", msg.seq, 0, MAX_SEQ)
    _check_time(msg)
    check_text("phase", msg.phase, 32, PHASE_PATTERN)
    check_text("mode", msg.mode, MAX_MODE_LEN)
    if (msg.lat_deg is None) != (msg.lon_deg is None):
        raise WireError("implausible", "lat_deg and lon_deg must both be set or both be None")
    check_optional_float("lat_deg", msg.lat_deg, *LAT_RANGE)
    check_optional_float("lon_deg", msg.lon_deg, *LON_RANGE)
    check_optional_float("alt_amsl_m", msg.alt_amsl_m, *ALT_AMSL_RANGE)
    check_optional_float("relative_alt_m", msg.relative_alt_m, *REL_ALT_RANGE)
    if msg.battery_pct is not None:
        check_int("battery_pct", msg.battery_pct, 0, 100)
    check_optional_float("battery_v", msg.battery_v, *BATTERY_V_RANGE)
    check_int("gps_fix", msg.gps_fix, 0, 8)  # MAVLink GPS_FIX_TYPE: 0 no GPS .. 8 PPP
    check_int("satellites", msg.satellites, 0, 255)
    check_int("neighbours", msg.neighbours, 0, MAX_SYSID)
    check_text("failsafe", msg.failsafe, 40, FAILSAFE_PATTERN)
    check_optional_float("failsafe_age_s", msg.failsafe_age_s, *AGE_RANGE)
    check_optional_float("clock_offset_s", msg.clock_offset_s, *CLOCK_OFFSET_RANGE)
    check_int("last_cmd_id", msg.last_cmd_id, 0, MAX_CMD_ID)
    check_float("uptime_s", msg.uptime_s, *AGE_RANGE)
    check_int("rejected", msg.rejected, 0, 2**63 - 1)
    check_int("frame_id", msg.frame_id, 0, 2**32 - 1)


def decode_status(payload: bytes, key_sysid: int | None = None) -> StatusMessage:
    """Decode and validate a status received on the key of `key_sysid` (None: any)."""
    check_size(payload, MAX_STATUS_BYTES)
    msg: StatusMessage = decode_exact(_status_decoder, payload, WIRE_VERSION,
                                      StatusMessage.__struct_fields__)  # type: ignore[assignment]
    validate_status(msg)
    _sysid_on_key(msg.sysid, key_sysid)
    return msg


def validate_command(msg: SwarmCommand) -> None:
    """Every field of a command: id, kind, distinct sorted targets, a reference only for go."""
    check_int("cmd_id", msg.cmd_id, 1, MAX_CMD_ID)
    if msg.kind not in COMMAND_KINDS:
        raise WireError("implausible", f"unknown command kind {msg.kind[:16]!r}")
    _check_time(msg)
    if msg.targets is not None:
        if not 1 <= len(msg.targets) <= MAX_SYSID:
            raise WireError("implausible", f"{len(msg.targets)} targets (1..{MAX_SYSID}, or None for all)")
        for sysid in msg.targets:
            check_int("target sysid", sysid, MIN_SYSID, MAX_SYSID)
        if list(msg.targets) != sorted(set(msg.targets)):
            raise WireError("implausible", "targets must be distinct and sorted")
    if msg.reference is not None:
        if msg.kind != "go":
            raise WireError("implausible", f"a reference point is only allowed with go, not {msg.kind}")
        lat, lon, alt = msg.reference
        check_float("reference lat_deg", lat, *LAT_RANGE)
        check_float("reference lon_deg", lon, *LON_RANGE)
        check_float("reference alt_amsl_m", alt, *ALT_AMSL_RANGE)


def decode_command(payload: bytes, key_kind: str | None = None) -> SwarmCommand:
    """Decode and validate a command received on ``cmd/<key_kind>`` (kind_mismatch if the
    body's kind differs from the key's)."""
    check_size(payload, MAX_COMMAND_BYTES)
    msg: SwarmCommand = decode_exact(_command_decoder, payload, WIRE_VERSION,
                                     SwarmCommand.__struct_fields__)  # type: ignore[assignment]
    validate_command(msg)
    if key_kind is not None and msg.kind != key_kind:
        raise WireError("kind_mismatch", f"command {msg.kind} on key cmd/{key_kind}")
    return msg


def validate_ack(msg: CommandAck) -> None:
    """Every field of an acknowledgement."""
    check_int("sysid", msg.sysid, MIN_SYSID, MAX_SYSID)
    check_int("cmd_id", msg.cmd_id, 1, MAX_CMD_ID)
    if msg.kind not in COMMAND_KINDS:
        raise WireError("implausible", f"unknown command kind {msg.kind[:16]!r}")
    check_text("detail", msg.detail, MAX_DETAIL_LEN)
    check_text("phase", msg.phase, 32, PHASE_PATTERN)
    _check_time(msg)


def decode_ack(payload: bytes, key_sysid: int | None = None) -> CommandAck:
    """Decode and validate an acknowledgement received on the key of `key_sysid`."""
    check_size(payload, MAX_ACK_BYTES)
    msg: CommandAck = decode_exact(_ack_decoder, payload, WIRE_VERSION,
                                   CommandAck.__struct_fields__)  # type: ignore[assignment]
    validate_ack(msg)
    _sysid_on_key(msg.sysid, key_sysid)
    return msg


def make_command(cmd_id: int, kind: str, sent_time_s: float, targets=None, reference=None) -> SwarmCommand:
    """A SwarmCommand with `targets` normalised (sorted, distinct) and validated; ValueError
    naming the field if it is not a command any vehicle would accept."""
    norm = None if targets is None else tuple(sorted(set(int(t) for t in targets)))
    ref = None if reference is None else tuple(float(v) for v in reference)
    if ref is not None and len(ref) != 3:
        raise ValueError("reference must be (lat_deg, lon_deg, alt_amsl_m)")
    msg = SwarmCommand(WIRE_VERSION, cmd_id, kind, norm, ref, float(sent_time_s))  # type: ignore[arg-type]
    try:
        validate_command(msg)
    except WireError as exc:
        raise ValueError(exc.detail or exc.reason) from None
    return msg


def make_ack(sysid: int, cmd: SwarmCommand, accepted: bool, detail: str, phase: str, sent_time_s: float) -> CommandAck:
    """An acknowledgement of `cmd`; `detail` is cut to its wire length and made printable."""
    clean = "".join(ch if " " <= ch <= "~" else "?" for ch in str(detail))[:MAX_DETAIL_LEN]
    return CommandAck(WIRE_VERSION, sysid, cmd.cmd_id, cmd.kind, bool(accepted), clean, phase, float(sent_time_s))


_STATUS_DEFAULTS = dict(mode="", armed=False, lat_deg=None, lon_deg=None, alt_amsl_m=None, relative_alt_m=None,
                        battery_pct=None, battery_v=None, gps_fix=0, satellites=0, neighbours=0, failsafe="",
                        failsafe_age_s=None, clock_offset_s=None, last_cmd_id=0, uptime_s=0.0, rejected=0,
                        frame_id=0)


def make_status(sysid: int, seq: int, sent_time_s: float, phase: str, flight_state: FlightState,
                **fields) -> StatusMessage:
    """A StatusMessage with every field not given at its "unknown" default (None, 0, "");
    ValueError naming the field if the result would be refused by receivers."""
    unknown = set(fields) - set(_STATUS_DEFAULTS)
    if unknown:
        raise ValueError(f"unknown status field {sorted(unknown)[0]!r}")
    values = {**_STATUS_DEFAULTS, **fields}
    msg = StatusMessage(WIRE_VERSION, sysid, seq, float(sent_time_s), phase, flight_state, **values)
    try:
        validate_status(msg)
    except WireError as exc:
        raise ValueError(exc.detail or exc.reason) from None
    return msg
