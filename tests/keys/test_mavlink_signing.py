"""`keys mavlink`: the key is made 0600 and sent with SETUP_SIGNING to a small pymavlink vehicle."""

from __future__ import annotations

import os
import socket
import stat
import subprocess
import sys
import threading
import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from shiner_uav.cli import main
from shiner_uav.keys.keyring import Keyring
from shiner_uav.keys.mavlink_signing import MAVLINK_EPOCH_UNIX_S, provision


class Vehicle(threading.Thread):
    """A UDP MAVLink vehicle: heartbeats at 10 Hz; on SETUP_SIGNING it stores the key and signs
    everything after, as ArduPilot does (unless `obey` is False)."""

    def __init__(self, sysid: int, obey: bool = True) -> None:
        super().__init__(daemon=True)
        self.sysid = sysid
        self.obey = obey
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.1)
        self.port = self.sock.getsockname()[1]
        self.peer = None
        self.setup: list = []
        self.stop = threading.Event()
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.mav.robust_parsing = True

    def run(self) -> None:
        next_hb = 0.0
        while not self.stop.is_set():
            try:
                data, addr = self.sock.recvfrom(4096)
                self.peer = addr
                for msg in self.mav.parse_buffer(data) or []:
                    if msg.get_type() == "SETUP_SIGNING" and msg.target_system == self.sysid:
                        self.setup.append(msg)
                        if self.obey:
                            self.mav.signing.secret_key = bytes(msg.secret_key)
                            self.mav.signing.timestamp = msg.initial_timestamp
                            self.mav.signing.sign_outgoing = True
            except socket.timeout:
                pass
            if self.peer and time.monotonic() >= next_hb:
                next_hb = time.monotonic() + 0.1
                hb = self.mav.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                               0, 0, 0)
                self.sock.sendto(hb.pack(self.mav), self.peer)

    def close(self) -> None:
        self.stop.set()
        self.join(timeout=2)
        self.sock.close()


def test_provisioning_sends_the_key_and_confirms_the_vehicle_signs(tmp_path):
    vehicle = Vehicle(4)
    vehicle.start()
    try:
        ring = Keyring.create(tmp_path / "k", "mav", [4])
        assert main(["keys", "mavlink", "--dir", str(ring.path), "--sysid", "4",
                     "--connect", f"udpout:127.0.0.1:{vehicle.port}", "--timeout", "10"]) == 0
    finally:
        vehicle.close()
    key_file = ring.secret_path("mavlink-4.key")
    assert stat.S_IMODE(os.stat(key_file).st_mode) == 0o600
    key = ring.mavlink_key(4)
    assert len(vehicle.setup) == 1 and bytes(vehicle.setup[0].secret_key) == key
    stamp_s = vehicle.setup[0].initial_timestamp / 1e5 + MAVLINK_EPOCH_UNIX_S
    assert abs(stamp_s - time.time()) < 60


def test_a_vehicle_that_ignores_setup_signing_is_reported(tmp_path):
    vehicle = Vehicle(5, obey=False)
    vehicle.start()
    try:
        result = provision(f"udpout:127.0.0.1:{vehicle.port}", 5, b"\x07" * 32, timeout_s=10, confirm_s=1.5)
    finally:
        vehicle.close()
    assert not result.confirmed and "no signed HEARTBEAT" in result.detail
    assert len(vehicle.setup) == 1


def test_no_vehicle_is_a_one_line_error(tmp_path):
    ring = Keyring.create(tmp_path / "k", "mav", [6])
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    r = subprocess.run([sys.executable, "-m", "shiner_uav.cli", "keys", "mavlink", "--dir", str(ring.path),
                        "--sysid", "6", "--connect", f"udpout:127.0.0.1:{port}", "--timeout", "1"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "no HEARTBEAT from sysid 6" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
