"""Stand-ins for mock-vehicle and `shiner-uav agent` that keep their process contracts, for orchestrator tests.

Run as `python stand_ins.py mock ARGS` or `python stand_ins.py agent ARGS` (the real
programs' flags). The agent "flies" by sending its position as a UDP datagram
("sysid north east armed") to its vehicle's port and writes a flight record
(--record DIR/sysid-N.jsonl: a header, one line per step); with --go operator it
waits for the go on a real Zenoh bus (insecure, shiner_uav.bus.endpoints), answers
go/hold/resume/land as the agent does and steps until the land; the mock records what
it hears as ground truth (time_s = seconds since the mock started) and logs
arm/takeoff/land/disarm events (each with unix_s); a MAVLink NAV_LAND on the
second --mavlink port lands the vehicle (the GCS path). STAND_IN_DIE=<sysid>:<step>
makes that agent exit 1 at that step; STAND_IN_HANG=1 makes agents ignore SIGTERM.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import sys
import time

from pymavlink import mavutil

try:
    import tomllib
except ImportError:  # pragma: no cover
    import tomli as tomllib


def mock(argv: list[str]) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--sysid", type=int)
    p.add_argument("--count", type=int)
    p.add_argument("--mavlink", action="append")
    p.add_argument("--layout")
    p.add_argument("--record")
    p.add_argument("--events")
    args, _ = p.parse_known_args(argv)
    port = int(args.mavlink[0].rsplit(":", 1)[1])
    gcs_port = int(args.mavlink[1].rsplit(":", 1)[1])
    with open(args.layout, "rb") as fh:
        spawn = tomllib.load(fh)["spawn_ne_m"]
    socks = {}
    for k in range(args.count):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", port + k))
        s.setblocking(False)
        socks[args.sysid + k] = s
    gcs = {}
    for k in range(args.count):
        gcs[args.sysid + k] = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port + k}",
                                                         source_system=args.sysid + k, source_component=1)
    state = {i: [spawn[i - args.sysid][0], spawn[i - args.sysid][1], 0.0, False] for i in socks}
    t0 = time.monotonic()
    rec = open(args.record, "w", buffering=1)
    rec.write("time_s,sysid,north_m,east_m,down_m,vn_mps,ve_mps,vd_mps,mode,armed,brightness\n")
    ev = open(args.events, "w", buffering=1)
    unix0 = time.time() - (time.monotonic() - t0)
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    print(f"mock-vehicle: ready {args.count} vehicles", flush=True)
    while not stop:
        now = time.monotonic() - t0
        for i, s in socks.items():
            while True:
                try:
                    data = s.recv(256).decode().split()
                except BlockingIOError:
                    break
                n, e, armed = float(data[1]), float(data[2]), data[3] == "1"
                was = state[i][3]
                if armed and not was:
                    ev.write(json.dumps({"time_s": now, "unix_s": unix0 + now, "sysid": i, "event": "arm"}) + "\n")
                    ev.write(json.dumps({"time_s": now, "unix_s": unix0 + now, "sysid": i, "event": "takeoff"}) + "\n")
                if was and not armed:
                    ev.write(json.dumps({"time_s": now, "unix_s": unix0 + now, "sysid": i, "event": "land"}) + "\n")
                    ev.write(json.dumps({"time_s": now, "unix_s": unix0 + now, "sysid": i, "event": "disarm"}) + "\n")
                state[i] = [n, e, -5.0 if armed else 0.0, armed]
            msg = gcs[i].recv_match(type="COMMAND_LONG", blocking=False)
            if msg is not None and msg.command == mavutil.mavlink.MAV_CMD_NAV_LAND:
                gcs[i].mav.command_ack_send(msg.command, mavutil.mavlink.MAV_RESULT_ACCEPTED)
                if state[i][3]:
                    ev.write(json.dumps({"time_s": now, "unix_s": unix0 + now, "sysid": i, "event": "land"}) + "\n")
                    ev.write(json.dumps({"time_s": now, "unix_s": unix0 + now, "sysid": i, "event": "disarm"}) + "\n")
                state[i][2:] = [0.0, False]
            n, e, d, armed = state[i]
            rec.write(f"{now:.3f},{i},{n:.3f},{e:.3f},{d:.3f},0,0,0,GUIDED,{int(armed)},0\n")
        time.sleep(0.1)
    return 0


def agent(argv: list[str]) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("agent")
    p.add_argument("--sysid", type=int)
    p.add_argument("--connect")
    p.add_argument("--config")
    p.add_argument("--steps", type=int)
    p.add_argument("--duration", type=float)
    p.add_argument("--record")
    p.add_argument("--go", default="now")
    p.add_argument("--swarm")
    p.add_argument("--zenoh-config")
    args, _ = p.parse_known_args(argv)
    if args.go == "operator":
        import asyncio

        return asyncio.run(_operated(args))
    return _go_now(args)


class _Flight:
    """What both stand-in agents share: the record, the mock's UDP port, the log."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.i = args.sysid
        self.record = open(os.path.join(args.record, f"sysid-{args.sysid}.jsonl"), "w", buffering=1)
        self.record.write(json.dumps({"type": "header", "sysid": args.sysid}) + "\n")
        with open(args.config, "rb") as fh:
            self.dt = tomllib.load(fh)["rule"]["dt_s"]
        self.port = int(args.connect.rsplit(":", 1)[1])
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        with open(os.path.join(os.path.dirname(args.config), "mock", "layout-0.toml"), "rb") as fh:
            self.n, self.e = tomllib.load(fh)["spawn_ne_m"][self.i - 1]
        self.steps = args.steps

    def say(self, **ev: object) -> None:
        print(json.dumps({"t": time.time(), "sysid": self.i, **ev}), flush=True)

    def send(self, armed: bool) -> None:
        self.sock.sendto(f"{self.i} {self.n} {self.e} {int(armed)}".encode(), ("127.0.0.1", self.port))

    def step(self, k: int) -> None:
        self.say(event="step", k=k, steps=self.steps, north_m=self.n, east_m=self.e, brightness=0.0, neighbours=2,
                 neighbour_age_s=[0.05, 0.1], compute_s=0.001, deadline_miss=False)
        mono = time.monotonic()
        self.record.write(json.dumps({"type": "step", "k": k, "t_s": mono, "unix_s": time.time(),
                                      "own": {"north_m": self.n, "east_m": self.e,
                                              "position_time_s": mono - 0.15}}) + "\n")
        self.n, self.e = 0.7 * self.n, 0.7 * self.e
        self.send(True)


def _go_now(args: argparse.Namespace) -> int:
    f = _Flight(args)
    stop = []
    if not os.environ.get("STAND_IN_HANG"):
        signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    else:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    die = os.environ.get("STAND_IN_DIE", "0:0").split(":")
    for phase in ("connecting", "arming", "takeoff"):
        f.say(event="phase", phase=phase)
    f.send(True)
    time.sleep(0.3)
    f.say(event="phase", phase="ready")
    time.sleep(0.3)
    f.say(event="phase", phase="swarming")
    for k in range(args.steps):
        if stop:
            break
        if f.i == int(die[0]) and k == int(die[1]):
            f.say(event="exit", code=1, reason="stand-in told to die")
            return 1
        f.step(k)
        time.sleep(f.dt)
    return _land(f, "landed")


def _land(f: _Flight, reason: str) -> int:
    f.say(event="phase", phase="ending")
    f.say(event="phase", phase="landing")
    time.sleep(0.2)
    f.send(False)
    f.say(event="phase", phase="done")
    f.say(event="exit", code=0, reason=reason)
    return 0


async def _operated(args: argparse.Namespace) -> int:
    """The operator's path over a real Zenoh bus (insecure): wait for the go, obey hold/resume, land."""
    import asyncio

    from shiner_uav.bus import open_bus
    from shiner_uav.bus.endpoints import DroneEndpoint

    f = _Flight(args)
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    if not os.environ.get("STAND_IN_HANG"):
        loop.add_signal_handler(signal.SIGTERM, stop.set)
    else:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    die = os.environ.get("STAND_IN_DIE", "0:0").split(":")
    bus = open_bus("zenoh", args.swarm, f.i, config_path=args.zenoh_config)
    endpoint = DroneEndpoint(bus, args.swarm, f.i)
    inbox: asyncio.Queue = asyncio.Queue()
    endpoint.on_command(inbox.put_nowait)
    phase = "waiting_go"

    def answer(cmd, accepted: bool, detail: str) -> None:
        f.say(event="operator", kind=cmd.kind, accepted=accepted, detail=detail, phase=phase)
        endpoint.acknowledge(cmd, accepted, detail, phase)

    def enter(new: str) -> None:
        nonlocal phase
        phase = new
        f.say(event="phase", phase=new)

    try:
        enter("connecting")
        enter("waiting_go")
        k, next_step, ends = 0, None, time.monotonic() + (args.duration or 1e9)
        while not stop.is_set():
            try:
                cmd = await asyncio.wait_for(inbox.get(), 0.02)
            except asyncio.TimeoutError:
                cmd = None
            if cmd is not None:
                if cmd.kind == "go" and phase == "waiting_go":
                    answer(cmd, True, "go: taking off")
                    for p in ("taking_control", "arming", "takeoff"):
                        enter(p)
                    f.send(True)
                    await asyncio.sleep(0.3)
                    enter("swarming")
                    next_step = time.monotonic()
                elif cmd.kind == "hold" and phase == "swarming":
                    enter("hold")
                    answer(cmd, True, "holding: stopped where it is")
                elif cmd.kind == "resume" and phase == "hold":
                    enter("swarming")
                    next_step = time.monotonic()
                    answer(cmd, True, "resuming swarming")
                elif cmd.kind == "land":
                    answer(cmd, True, "landing")
                    return _land(f, "operator land")
                else:
                    answer(cmd, False, f"not in {phase}")
            if phase == "swarming" and next_step is not None and time.monotonic() >= next_step:
                if f.i == int(die[0]) and k == int(die[1]):
                    f.say(event="exit", code=1, reason="stand-in told to die")
                    return 1
                f.step(k)
                k += 1
                next_step += f.dt
                if time.monotonic() > ends:
                    return _land(f, "run complete")
        return _land(f, "signal") if phase not in ("waiting_go", "connecting") else 0
    finally:
        bus.close()


if __name__ == "__main__":
    sys.exit({"mock": mock, "agent": agent}[sys.argv[1]](sys.argv[2:]))
