"""Benchmark: one mock-vehicle process hosting N vehicles, a client commanding each at 10 Hz.

    python -m mock_vehicle.bench [--sizes 1,10,100,250] [--window-s 8] [--port 15800]

For every N it starts `mock-vehicle --count N` (MOCK_BOOT_SCALE 0.01), asks every vehicle
for the streams below with SET_MESSAGE_INTERVAL (ArduPilot streams nothing unasked), puts
it in GUIDED once its EKF is ready, arms it and takes it off, then streams velocity
setpoints to each at 10 Hz (plus a GCS heartbeat at 1 Hz) while counting what comes back
per message id. It prints the CPU the mock process
used (share of one core, and per vehicle) and the achieved stream rates against the
default rates. The client only reads message ids from the frame headers, so it stays
light enough to leave the CPU to the process under test.
"""

from __future__ import annotations

import argparse
import selectors
import socket
import subprocess
import sys
import time
from collections import defaultdict

import psutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

# the streams asked for, Hz (the set the mock streamed by default before it streamed nothing unasked)
STREAM_RATES_HZ = {1: 1.0, 2: 1.0, 24: 2.0, 30: 4.0, 32: 5.0, 33: 5.0, 74: 2.0, 147: 1.0, 245: 1.0, 242: 0.5}

NAMES = {
    0: "HEARTBEAT", 1: "SYS_STATUS", 2: "SYSTEM_TIME", 24: "GPS_RAW_INT", 30: "ATTITUDE", 32: "LOCAL_POSITION_NED",
    33: "GLOBAL_POSITION_INT", 74: "VFR_HUD", 147: "BATTERY_STATUS", 242: "HOME_POSITION", 245: "EXTENDED_SYS_STATE",
    251: "NAMED_VALUE_FLOAT",
}


def frame_ids(data: bytes) -> list[int]:
    """Message ids of the MAVLink 2 frames in one datagram (header only, no decode)."""
    ids = []
    i = 0
    n = len(data)
    while i + 10 <= n:
        if data[i] != 0xFD:
            break
        length = data[i + 1]
        signed = data[i + 2] & 1
        ids.append(data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16))
        i += 12 + length + (13 if signed else 0)
    return ids


def run_size(n: int, port: int, window_s: float, sensor_hz: float) -> dict[str, float]:
    """Benchmark one process with n vehicles; returns the figures."""
    args = [sys.executable, "-m", "mock_vehicle.cli", "--count", str(n), "--mavlink", f"udpin:127.0.0.1:{port}",
            "--param", "MOCK_BOOT_SCALE=0.01", "--param", "PILOT_SPEED_UP=500", "--param", "WPNAV_SPEED_UP=500",
            "--field", "cone", "--sensor-rate-hz", str(sensor_hz)]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        if "ready" not in line:
            raise RuntimeError(f"mock-vehicle did not start: {proc.stderr.read()}")
        sel = selectors.DefaultSelector()
        socks = []
        mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        for k in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.connect(("127.0.0.1", port + k))
            s.setblocking(False)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            sel.register(s, selectors.EVENT_READ, k)
            socks.append(s)

        def send(k: int, msg) -> None:
            try:
                socks[k].send(msg.pack(mav))
            except OSError:
                pass
            mav.seq = (mav.seq + 1) % 256

        counts: list[dict[int, int]] = [defaultdict(int) for _ in range(n)]
        counting = [False]

        def pump(until: float) -> None:
            while True:
                left = until - time.monotonic()
                if left <= 0:
                    return
                for key, _ in sel.select(left):
                    k = key.data
                    while True:
                        try:
                            data = key.fileobj.recv(65535)
                        except (BlockingIOError, ConnectionRefusedError):
                            break
                        if counting[0]:
                            for msg_id in frame_ids(data):
                                counts[k][msg_id] += 1

        hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
        for k in range(n):
            send(k, hb)
        pump(time.monotonic() + 0.3)
        for msg_id, hz in STREAM_RATES_HZ.items():
            for k in range(n):
                send(k, mavlink.MAVLink_command_long_message(1 + k, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                             msg_id, 1e6 / hz, 0, 0, 0, 0, 0))
            pump(time.monotonic() + 0.02)
        pump(time.monotonic() + 1.0)  # the EKF uses the GPS at 0.4 s
        for cmd in ((mavlink.MAV_CMD_DO_SET_MODE, 1, 4), (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1),
                    (mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10)):
            p = list(cmd[1:]) + [0.0] * (8 - len(cmd))
            for k in range(n):
                send(k, mavlink.MAVLink_command_long_message(1 + k, 1, cmd[0], 0, *p[:7]))
            pump(time.monotonic() + 0.2)
        pump(time.monotonic() + 4.0)  # climb

        ps = psutil.Process(proc.pid)
        me = psutil.Process()
        period = 0.1
        next_send = time.monotonic()
        next_hb = next_send
        t_start = None
        cpu0 = me0 = None
        end = time.monotonic() + window_s + 1.0
        while time.monotonic() < end:
            now = time.monotonic()
            if t_start is None and now >= end - window_s:
                counting[0] = True
                t_start = now
                c = ps.cpu_times()
                cpu0 = c.user + c.system
                m = me.cpu_times()
                me0 = m.user + m.system
            if now >= next_hb:
                for k in range(n):
                    send(k, hb)
                next_hb += 1.0
            if now >= next_send:
                for k in range(n):
                    send(k, mavlink.MAVLink_set_position_target_local_ned_message(
                        0, 1 + k, 1, mavlink.MAV_FRAME_LOCAL_NED, 3527, 0, 0, 0, 1.0, 0.5, 0, 0, 0, 0, 0, 0))
                next_send += period
            pump(min(next_send, next_hb))
        wall = time.monotonic() - t_start
        c = ps.cpu_times()
        cpu = c.user + c.system - cpu0
        m = me.cpu_times()
        client_cpu = m.user + m.system - me0
        rates = {}
        expected = dict(STREAM_RATES_HZ)
        expected[0] = 1.0
        expected[251] = sensor_hz
        for msg_id, hz in sorted(expected.items()):
            per_vehicle = [counts[k][msg_id] / wall for k in range(n)]
            rates[msg_id] = (hz, min(per_vehicle), sum(per_vehicle) / n)
        for s in socks:
            s.close()
        proc.terminate()
        _, err = proc.communicate(timeout=10)
        counters = err.strip().splitlines()[-1] if err.strip() else ""
        return {"n": n, "cpu_core": cpu / wall, "cpu_per_vehicle": cpu / wall / n, "client_core": client_cpu / wall,
                "rates": rates, "counters": counters}
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print a table."""
    p = argparse.ArgumentParser(prog="python -m mock_vehicle.bench", description=__doc__.splitlines()[0])
    p.add_argument("--sizes", default="1,10,100,250", help="comma-separated vehicle counts")
    p.add_argument("--window-s", type=float, default=8.0, help="measurement window per size, s")
    p.add_argument("--port", type=int, default=15800, help="first UDP port (vehicle k uses port + k)")
    p.add_argument("--sensor-rate-hz", type=float, default=5.0)
    args = p.parse_args(argv)
    try:
        sizes = [int(x) for x in args.sizes.split(",") if x]
    except ValueError:
        print(f"bench: error: --sizes must be integers, got {args.sizes!r}", file=sys.stderr)
        return 2
    print(f"mock_vehicle bench: {psutil.cpu_count()} CPUs, window {args.window_s:g} s, setpoints 10 Hz per vehicle")
    for n in sizes:
        r = run_size(n, args.port, args.window_s, args.sensor_rate_hz)
        print(f"\nN = {n:4d}: mock process {100 * r['cpu_core']:6.1f} % of one core, "
              f"{1000 * r['cpu_per_vehicle']:.2f} ms CPU per vehicle per s ({100 * r['cpu_per_vehicle']:.2f} % core); "
              f"client {100 * r['client_core']:.1f} % core")
        print(f"  {r['counters']}")
        print("  message               set Hz   min Hz  mean Hz")
        for msg_id, (hz, low, mean) in r["rates"].items():
            print(f"  {NAMES.get(msg_id, msg_id):20s} {hz:6.2f}  {low:7.2f}  {mean:7.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
