"""Hostile payloads for the fuzz and attack scripts (and tests): what a broken radio or an
attacker without keys can put on the bus. Pure: a seeded `random.Random` in, bytes out.

Every generator returns (category, key, payload). Categories: ``random_bytes``,
``mutated`` (a valid message, signed or not, with bytes flipped, cut or inserted),
``extreme`` (well-formed arrays with values outside every physical range: 1e308,
subnormals, NaN, inf, huge integers, wrong types), ``wrong_length`` (valid arrays with an
element too many or too few), ``forged_signature`` (an envelope with a plausible stamp and
a signature made of noise), ``bad_key`` (payloads on keys outside the scheme).
"""

from __future__ import annotations

import math
import random
from typing import Iterator, Sequence

import msgspec

from shiner_uav.bus import envelope
from shiner_uav.bus.keyexpr import COMMAND_KINDS, KEY_PREFIX, ack_key, cmd_key, state_key, status_key
from shiner_uav.bus.messages import encode_message, make_ack, make_command, make_status
from shiner_uav.bus.wire import WIRE_VERSION, FlightState, StateMessage, encode_state

CATEGORIES = ("random_bytes", "mutated", "extreme", "wrong_length", "forged_signature", "bad_key")
EXTREMES = (1e308, -1e308, 5e-324, -2.2e-310, math.nan, math.inf, -math.inf, 2**63, -(2**63), 2**64 - 1,
            True, "text", b"\x00", None, [1, 2], 1e6 + 1, -1.0)


def state_body(sysid: int, seq: int, unix_s: float, north_m: float = 0.0, east_m: float = 0.0,
               down_m: float = -20.0, state: FlightState = FlightState.SWARMING) -> bytes:
    """A valid unsigned state body (what an attacker builds with the project's own encoder)."""
    return encode_state(StateMessage(WIRE_VERSION, sysid, seq, unix_s, north_m, east_m, down_m, 0.0, 0.0, 0.0,
                                     1.0, state))


def forged_envelope(body: bytes, stamp_us: int, rng: random.Random) -> bytes:
    """`body` in an envelope whose signature is noise (no key can make it verify)."""
    return envelope.head(stamp_us) + body + rng.randbytes(envelope.SIGNATURE_BYTES)


def body_of(payload: bytes) -> bytes:
    """The message inside a signed envelope (signatures do not hide content), else `payload`."""
    parts = envelope.split(payload)
    return parts[2] if parts is not None else payload


def _mutate(data: bytes, rng: random.Random) -> bytes:
    buf = bytearray(data)
    for _ in range(rng.randint(1, 6)):
        action = rng.random()
        if action < 0.5 and buf:
            buf[rng.randrange(len(buf))] = rng.randrange(256)
        elif action < 0.75 and buf:
            del buf[rng.randrange(len(buf)):]
        else:
            pos = rng.randrange(len(buf) + 1)
            buf[pos:pos] = rng.randbytes(rng.randint(1, 8))
    return bytes(buf)


def _valid_bodies(swarm: str, sysid: int, unix_s: float, rng: random.Random) -> list[tuple[str, bytes]]:
    cmd = make_command(rng.randint(1, 2**40), rng.choice(COMMAND_KINDS), unix_s)
    return [
        (state_key(swarm, sysid), state_body(sysid, rng.randint(0, 2**40), unix_s, rng.uniform(-50, 50),
                                             rng.uniform(-50, 50))),
        (status_key(swarm, sysid), encode_message(make_status(sysid, 1, unix_s, "swarming", FlightState.SWARMING))),
        (cmd_key(swarm, cmd.kind), encode_message(cmd)),
        (ack_key(swarm, sysid), encode_message(make_ack(sysid, cmd, True, "ok", "hold", unix_s))),
    ]


def malformed(
    rng: random.Random,
    swarm: str,
    sysids: Sequence[int],
    unix_s: float,
    genuine: Sequence[tuple[str, bytes]] = (),
    stamp_us: int | None = None,
) -> Iterator[tuple[str, str, bytes]]:
    """An endless stream of hostile (category, key, payload), cycling through CATEGORIES.

    `sysids`: the sysids to aim at (real drones' keys and phantoms); `genuine`: captured
    real payloads to mutate; `stamp_us`: a plausible signing stamp (default from unix_s)."""
    stamp = int(unix_s * 1e6) if stamp_us is None else stamp_us
    while True:
        for category in CATEGORIES:
            sysid = rng.choice(list(sysids))
            bodies = _valid_bodies(swarm, sysid, unix_s, rng)
            key, body = rng.choice(bodies)
            if category == "random_bytes":
                yield category, key, rng.randbytes(rng.randint(0, 300))
            elif category == "mutated":
                source = rng.choice(list(genuine)) if genuine and rng.random() < 0.5 else (key, body)
                yield category, source[0], _mutate(source[1], rng)
            elif category == "extreme":
                fields = list(msgspec.msgpack.decode(body))
                for _ in range(rng.randint(1, 3)):
                    fields[rng.randrange(1, len(fields))] = rng.choice(EXTREMES)
                try:
                    yield category, key, msgspec.msgpack.encode(fields)
                except (OverflowError, TypeError):  # 2**64 - 1 negative etc.: still a hostile bytes stream
                    yield category, key, rng.randbytes(40)
            elif category == "wrong_length":
                fields = list(msgspec.msgpack.decode(body))
                fields = fields + [rng.choice(EXTREMES[:8])] if rng.random() < 0.5 else fields[:-1]
                yield category, key, msgspec.msgpack.encode(fields)
            elif category == "forged_signature":
                yield category, key, forged_envelope(body, stamp + rng.randint(0, 5_000_000), rng)
            else:
                bad = rng.choice([f"{KEY_PREFIX}/{swarm}/state/0", f"{KEY_PREFIX}/{swarm}/state/256",
                                  f"{KEY_PREFIX}/{swarm}/pose/{sysid}", f"{KEY_PREFIX}/{swarm}/cmd/explode",
                                  f"{KEY_PREFIX}/{swarm}/state/{sysid}/x", f"{KEY_PREFIX}/{swarm}/ack/007"])
                yield category, bad, body
