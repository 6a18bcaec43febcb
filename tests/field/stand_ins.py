"""Stand-ins for mock-vehicle and `shiner-uav agent` that keep their process contracts, for orchestrator tests.

Run as `python stand_ins.py mock ARGS` or `python stand_ins.py agent ARGS` (the real
programs' flags). The agent "flies" by sending its position as a UDP datagram
("sysid north east armed") to its vehicle's port and writes a flight record
(--record DIR/sysid-N.jsonl: a header, one line per step); the mock records what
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
    p.add_argument("--record")
    args, _ = p.parse_known_args(argv)
    record = open(os.path.join(args.record, f"sysid-{args.sysid}.jsonl"), "w", buffering=1)
    record.write(json.dumps({"type": "header", "sysid": args.sysid}) + "\n")
    with open(args.config, "rb") as fh:
        dt = tomllib.load(fh)["rule"]["dt_s"]
    port = int(args.connect.rsplit(":", 1)[1])
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stop = []
    if not os.environ.get("STAND_IN_HANG"):
        signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    else:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    die = os.environ.get("STAND_IN_DIE", "0:0").split(":")
    i = args.sysid

    def say(**ev: object) -> None:
        print(json.dumps({"t": time.time(), "sysid": i, **ev}), flush=True)

    with open(os.path.join(os.path.dirname(args.config), "mock", "layout-0.toml"), "rb") as fh:
        n, e = tomllib.load(fh)["spawn_ne_m"][i - 1]
    for phase in ("connecting", "arming", "takeoff"):
        say(event="phase", phase=phase)
    sock.sendto(f"{i} {n} {e} 1".encode(), ("127.0.0.1", port))
    time.sleep(0.3)
    say(event="phase", phase="ready")
    time.sleep(0.3)
    say(event="phase", phase="swarming")
    for k in range(args.steps):
        if stop:
            break
        if i == int(die[0]) and k == int(die[1]):
            say(event="exit", code=1, reason="stand-in told to die")
            return 1
        say(event="step", k=k, steps=args.steps, north_m=n, east_m=e, brightness=0.0, neighbours=2,
            neighbour_age_s=[0.05, 0.1], compute_s=0.001, deadline_miss=False)
        mono = time.monotonic()
        record.write(json.dumps({"type": "step", "k": k, "t_s": mono, "unix_s": time.time(),
                                 "own": {"north_m": n, "east_m": e, "position_time_s": mono - 0.15}}) + "\n")
        n, e = 0.7 * n, 0.7 * e
        sock.sendto(f"{i} {n} {e} 1".encode(), ("127.0.0.1", port))
        time.sleep(dt)
    say(event="phase", phase="ending")
    say(event="phase", phase="landing")
    time.sleep(0.2)
    sock.sendto(f"{i} {n} {e} 0".encode(), ("127.0.0.1", port))
    say(event="phase", phase="done")
    say(event="exit", code=0, reason="landed")
    return 0


if __name__ == "__main__":
    sys.exit({"mock": mock, "agent": agent}[sys.argv[1]](sys.argv[2:]))
