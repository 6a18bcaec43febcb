"""Fuzz a running mock over UDP: malformed MAVLink in, then check it still streams and flies.

    python -m mock_vehicle.fuzz [--count 100000] [--autopilot ardupilot|px4] [--port 15900]
                                [--rate 5000] [--seed 1] [--signing]

Starts `mock-vehicle` (MOCK_BOOT_SCALE 0.05) on udpin:127.0.0.1:PORT, flies it (GUIDED or
OFFBOARD, arm, take off), then sends COUNT datagrams from a hostile peer: random garbage,
truncated frames, frames with a bad CRC, frames with one bit flipped, MAVLink 1 frames,
and valid frames of the messages the mock handles with extreme field values (NaN, inf,
type limits, random bytes). Then it checks that the process is alive, that it still
streams what was asked at the asked rate, and that it still flies (a fresh arm, take-off
and a velocity setpoint that moves it). It prints the counts: sent by kind, rejected by
kind (the mock's own counters, from its stop line), alive, streaming, flying. Exit status
0 only if all three hold.
"""

from __future__ import annotations

import argparse
import ast
import math
import random
import socket
import subprocess
import sys
import time
from typing import Any, Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mock_vehicle import params as P
from mock_vehicle import wire

EXTREME_FLOATS = (0.0, -0.0, 1.0, -1.0, math.nan, math.inf, -math.inf, 3.4028234e38, -3.4028234e38, 1e-45, 1e30,
                  -1e30, 2.0 ** 31, 2.0 ** 32, 1e9, -1e9)
INT_LIMITS = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767), "uint16_t": (0, 65535),
              "int32_t": (-(2 ** 31), 2 ** 31 - 1), "uint32_t": (0, 2 ** 32 - 1), "int64_t": (-(2 ** 63), 2 ** 63 - 1),
              "uint64_t": (0, 2 ** 64 - 1), "uint8_t_mavlink_version": (0, 255)}
# the messages the mock handles (and a few it does not), targeted by the "extreme" frames
MESSAGES = (
    "HEARTBEAT", "COMMAND_LONG", "COMMAND_INT", "SET_MODE", "SET_POSITION_TARGET_LOCAL_NED",
    "SET_POSITION_TARGET_GLOBAL_INT", "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET", "REQUEST_DATA_STREAM",
    "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT", "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM",
    "MISSION_CLEAR_ALL", "MISSION_ACK", "FILE_TRANSFER_PROTOCOL", "TIMESYNC", "SETUP_SIGNING", "RADIO_STATUS",
    "SYSTEM_TIME", "PING", "STATUSTEXT",
)
COMMANDS = (176, 400, 22, 21, 20, 17, 511, 510, 512, 520, 178, 192, 185, 246, 31000, 0, 65535)
KINDS = ("garbage", "truncated", "bad_crc", "bitflip", "mavlink1", "extreme")
PARAM_NAMES = sorted(set(P.ARDUPILOT) | set(P.PX4))


def message_class(name: str) -> Any:
    return getattr(mavlink, f"MAVLink_{name.lower()}_message")


def extreme_value(rng: random.Random, ftype: str, length: int) -> Any:
    """A hostile value for a field of this MAVLink type (arrays and strings of the right length)."""
    if ftype == "char":
        return bytes(rng.randrange(256) for _ in range(rng.randrange(length + 1)))
    if length:
        return [extreme_value(rng, ftype, 0) for _ in range(length)]
    if ftype in ("float", "double"):
        return rng.choice(EXTREME_FLOATS) if rng.random() < 0.7 else rng.uniform(-1e6, 1e6)
    low, high = INT_LIMITS[ftype]
    return rng.choice((low, high, 0, 1, rng.randint(low, high)))


def extreme_message(rng: random.Random, sysid: int, signing: bool = True) -> Any:
    """A valid message of a handled type, fields hostile; mostly addressed to sysid.

    Without signing SETUP_SIGNING is left out: it would (rightly) lock every unsigned peer out.
    """
    cls = message_class(rng.choice(MESSAGES if signing else [m for m in MESSAGES if m != "SETUP_SIGNING"]))
    values = {}
    for name, ftype, length in wire.fields(cls):
        values[name] = extreme_value(rng, ftype, length)
    if "target_system" in values and rng.random() < 0.8:
        values["target_system"] = rng.choice((sysid, 0))
    if "target_component" in values and rng.random() < 0.8:
        values["target_component"] = rng.choice((1, 0))
    if "command" in values and rng.random() < 0.8:
        values["command"] = rng.choice(COMMANDS)
    if "param_id" in values and rng.random() < 0.7:
        values["param_id"] = rng.choice(PARAM_NAMES).encode()
    return cls(**values)


def frame(rng: random.Random, kind: str, sysid: int, mav: Any, mav1: Any, signing: bool = True) -> bytes:
    """One hostile datagram of the given kind."""
    if kind == "garbage":
        return bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
    msg = extreme_message(rng, sysid, signing)
    try:
        buf = bytearray(msg.pack(mav1 if kind == "mavlink1" else mav))
    except Exception:  # values pymavlink cannot pack (out of its type): send them as raw garbage instead
        return bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
    if kind == "truncated":
        return bytes(buf[: rng.randrange(1, len(buf))])
    if kind == "bad_crc":
        buf[-1 if buf[0] == 0xFE or not buf[2] & 1 else -14] ^= 0xFF
    elif kind == "bitflip":
        i = rng.randrange(len(buf))
        buf[i] ^= 1 << rng.randrange(8)
    return bytes(buf)


class Vehicle:
    """A well-behaved ground station (255/190) to fly the mock and watch its streams."""

    def __init__(self, port: int, sysid: int = 1) -> None:
        self.sysid = sysid
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.connect(("127.0.0.1", port))
        self.sock.setblocking(False)
        self.mav = mavlink.MAVLink(None, 255, 190)
        self.mav.robust_parsing = True
        self.latest: dict[str, Any] = {}
        self.counts: dict[str, int] = {}
        self.acks: list[Any] = []

    def send(self, msg: Any) -> None:
        try:
            self.sock.send(msg.pack(self.mav))
        except OSError:
            pass

    def pump(self, seconds: float = 0.0, every: Callable[[], None] | None = None) -> None:
        end = time.monotonic() + seconds
        while True:
            while True:
                try:
                    data = self.sock.recv(65535)
                except (BlockingIOError, ConnectionRefusedError):
                    break
                for m in self.mav.parse_buffer(data) or []:
                    t = m.get_type()
                    if m.get_srcSystem() == self.sysid:
                        self.latest[t] = m
                        self.counts[t] = self.counts.get(t, 0) + 1
                        if t == "COMMAND_ACK":
                            self.acks.append(m)
            if time.monotonic() >= end:
                return
            if every is not None:
                every()
            time.sleep(0.05)

    def command(self, command: int, *params: float, tries: int = 6) -> int | None:
        p = list(params) + [0.0] * (7 - len(params))
        for _ in range(tries):
            self.acks.clear()
            self.send(mavlink.MAVLink_command_long_message(self.sysid, 1, command, 0, *p))
            self.pump(0.5)
            got = [a.result for a in self.acks if a.command == command]
            if got:
                return got[-1]
        return None

    def fly(self, px4: bool, timeout_s: float = 30.0) -> bool:
        """Arm, take off and move north: True if it climbs and moves."""
        hb = lambda: self.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))  # noqa: E731
        for msg_id in (33, 245, 193):
            self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 100_000)
        deadline = time.monotonic() + timeout_s
        sp = lambda vn, vd: self.send(mavlink.MAVLink_set_position_target_local_ned_message(  # noqa: E731
            0, self.sysid, 1, mavlink.MAV_FRAME_LOCAL_NED, 3527, 0, 0, 0, vn, 0, vd, 0, 0, 0, 0, 0))
        while time.monotonic() < deadline:
            hb()
            if px4:
                sp(0.0, -1.0)
                self.pump(0.3)
                self.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0)
                ok = self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
            else:
                self.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4)
                ok = self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0 and \
                    self.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5) == 0
            gpi = self.latest.get("GLOBAL_POSITION_INT")
            if ok or (gpi is not None and gpi.relative_alt > 2000 and self.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4) == 0):
                break
            self.pump(1.0)
        else:
            return False
        self.pump(4.0, every=(lambda: sp(0.0, -1.0)) if px4 else hb)
        gpi0 = self.latest.get("GLOBAL_POSITION_INT")
        self.pump(3.0, every=lambda: (hb(), sp(2.0, 0.0)))
        gpi1 = self.latest.get("GLOBAL_POSITION_INT")
        return bool(gpi0 and gpi1 and gpi1.relative_alt > 2000 and gpi1.lat != gpi0.lat)

    def reset(self, flavour: str) -> None:
        """What an operator does after an attack: motors off, every parameter back to its default."""
        self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)
        table = P.PX4 if flavour == "px4" else P.ARDUPILOT
        store = P.ParamStore(table, bytewise=flavour == "px4")
        for name in table:
            if name in ("SYSID_THISMAV", "MAV_SYS_ID"):
                continue
            self.send(mavlink.MAVLink_param_set_message(self.sysid, 1, name.encode(), store.wire_value(name),
                                                        store.type_of(name)))
            self.pump(0.01)
        self.pump(3.0)  # on the ground, disarmed

    def streaming(self, seconds: float = 2.0) -> float:
        """GLOBAL_POSITION_INT per second now (asked at 10 Hz)."""
        self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 33, 100_000)
        before = self.counts.get("GLOBAL_POSITION_INT", 0)
        self.pump(seconds, every=lambda: self.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)))
        return (self.counts.get("GLOBAL_POSITION_INT", 0) - before) / seconds


def run(args: argparse.Namespace) -> int:
    rng = random.Random(args.seed)
    key_args: list[str] = []
    if args.signing:
        import tempfile

        keyfile = tempfile.NamedTemporaryFile("wb", suffix=".key", delete=False)
        keyfile.write(bytes(range(32)))
        keyfile.close()
        key_args = ["--signing-key", keyfile.name]
    cmd = [sys.executable, "-m", "mock_vehicle.cli", "--mavlink", f"udpin:127.0.0.1:{args.port}", "--autopilot",
           args.autopilot, "--param", "MOCK_BOOT_SCALE=0.05", *key_args]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        if "ready" not in proc.stdout.readline():
            print(f"fuzz: mock-vehicle did not start: {proc.stderr.read().strip()}", file=sys.stderr)
            return 2
        px4 = args.autopilot == "px4"
        good = Vehicle(args.port)
        if args.signing:
            good.mav.signing.secret_key = bytes(range(32))
            good.mav.signing.sign_outgoing = True
            good.mav.signing.link_id = 1
            from mock_vehicle.signing import signing_timestamp_now

            good.mav.signing.timestamp = signing_timestamp_now()
        flying_before = good.fly(px4)
        hostile = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        hostile.connect(("127.0.0.1", args.port))
        mav = mavlink.MAVLink(None, 77, 1)
        mav1 = mavlink.MAVLink(None, 77, 1)
        mav1.WIRE_PROTOCOL_VERSION = "1.0"
        sent = {kind: 0 for kind in KINDS}
        t0 = time.monotonic()
        for i in range(args.count):
            kind = rng.choice(KINDS)
            data = frame(rng, kind, 1, mav, mav1, args.signing)
            try:
                hostile.send(data)
                sent[kind] += 1
            except OSError:
                pass
            if args.rate > 0 and i % 100 == 99:
                lag = (i + 1) / args.rate - (time.monotonic() - t0)
                if lag > 0:
                    time.sleep(lag)
                good.pump()
        fuzz_s = time.monotonic() - t0
        good.pump(1.0)
        alive = proc.poll() is None and good.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 148) == 0
        rate = good.streaming() if alive else 0.0
        if alive:
            good.reset(args.autopilot)
        flying = alive and good.fly(px4)
    finally:
        proc.terminate()
        try:
            _, err = proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate()
    counters = _counters(err)
    rejected = {k: counters.get(k, 0) for k in ("bad_data", "truncated", "unknown_msgid", "unsigned", "bad_signature",
                                                 "replay", "old_timestamp", "wrong_target", "bad_setpoint",
                                                 "ignored_setpoint", "unknown_param", "refused_param", "unknown_command",
                                                 "rejected_command", "ignored_message", "encode_clamped", "encode_errors",
                                                 "handler_errors")}
    streaming = rate >= 8.0
    print(f"fuzz: {args.autopilot}, seed {args.seed}, {sum(sent.values())} datagrams in {fuzz_s:.1f} s "
          f"({sum(sent.values()) / max(fuzz_s, 1e-9):.0f}/s), signing {'on' if args.signing else 'off'}")
    print("  sent by kind:     " + ", ".join(f"{k} {v}" for k, v in sent.items()))
    print("  mock counters:    " + ", ".join(f"{k} {v}" for k, v in rejected.items()))
    print(f"  messages handled: {counters.get('messages_in', 0)} of {counters.get('packets_in', 0)} packets")
    print(f"  flying before:    {'yes' if flying_before else 'no'}")
    print(f"  alive:            {'yes' if alive else 'no'}")
    print(f"  streaming:        {'yes' if streaming else 'no'} (GLOBAL_POSITION_INT {rate:.1f} Hz, asked 10 Hz)")
    print(f"  flying after:     {'yes' if flying else 'no'}")
    return 0 if alive and streaming and flying else 1


def _counters(stderr: str) -> dict[str, int]:
    """The counters dict of the mock's stop line."""
    for line in reversed(stderr.strip().splitlines()):
        if "counters {" in line:
            try:
                return ast.literal_eval(line[line.index("counters {") + len("counters "):])
            except (ValueError, SyntaxError):
                return {}
    return {}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m mock_vehicle.fuzz", description=__doc__.splitlines()[0])
    p.add_argument("--count", type=int, default=100_000, help="hostile datagrams to send")
    p.add_argument("--autopilot", choices=("ardupilot", "px4"), default="ardupilot")
    p.add_argument("--port", type=int, default=15900)
    p.add_argument("--rate", type=float, default=5000.0, help="datagrams per second (0: as fast as possible)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--signing", action="store_true", help="run the mock with a signing key (the fuzz is unsigned)")
    args = p.parse_args(argv)
    if args.count < 0 or not 1 <= args.port <= 65535:
        print("fuzz: error: --count must be >= 0 and --port 1-65535", file=sys.stderr)
        return 2
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
