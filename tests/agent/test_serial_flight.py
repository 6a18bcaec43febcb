"""A real `shiner-uav agent` flies a real `mock-vehicle` over a serial port: a pseudo-terminal
whose other end a relay in this test bridges to the mock's UDP port, reached through a symlink as
udev names a USB flight controller. Mid-flight the cable is pulled (both ends of the pty closed,
the path dangling), then plugged back at the same path: the agent stops sending, reopens the port
with backoff, finds the vehicle still in GUIDED and resumes."""

from __future__ import annotations

import os
import pty
import select
import socket
import subprocess
import threading
import time
import uuid
from pathlib import Path

import pytest

from .processes import AGENT, Agent, _config, free_ports, procs  # noqa: F401 (procs is a fixture)


class PtyRelay(threading.Thread):
    """pty master <-> UDP to the mock; pull() closes the pty, plug() makes a new one at the same path."""

    def __init__(self, path: Path, port: int) -> None:
        super().__init__(daemon=True)
        self.path = path
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.connect(("127.0.0.1", port))
        self.lock = threading.Lock()
        self.done = threading.Event()
        self.master = self.slave = -1
        self.plug()

    def plug(self) -> None:
        with self.lock:
            self.master, self.slave = pty.openpty()
            os.set_blocking(self.master, False)
            tmp = self.path.with_suffix(".new")
            tmp.unlink(missing_ok=True)
            tmp.symlink_to(os.ttyname(self.slave))
            tmp.replace(self.path)

    def pull(self) -> None:
        with self.lock:
            for fd in (self.master, self.slave):
                os.close(fd)
            self.master = self.slave = -1

    def run(self) -> None:
        while not self.done.is_set():
            with self.lock:
                master = self.master
            fds = [self.sock] + ([master] if master >= 0 else [])
            readable, _, _ = select.select(fds, [], [], 0.05)
            with self.lock:
                if self.master != master:
                    continue  # pulled or plugged meanwhile
                for fd in readable:
                    try:
                        if fd is self.sock:
                            data = self.sock.recv(65536)
                            if self.master >= 0:
                                os.write(self.master, data)
                        else:
                            self.sock.send(os.read(self.master, 65536))
                    except (BlockingIOError, OSError):
                        pass  # a full pty or a vanished peer: a lost packet, as on a real wire

    def close(self) -> None:
        self.done.set()
        self.join(timeout=2)
        if self.master >= 0:
            self.pull()
        self.sock.close()


# pymavlink by default; SHINER_AGENT_MATRIX=1 also flies the mavsdk backend (through our own serial transport)
@pytest.mark.parametrize("backend", ["pymavlink", "mavsdk"] if os.environ.get("SHINER_AGENT_MATRIX") else ["pymavlink"])
def test_serial_flight_survives_the_cable_pulled_and_plugged_back_mid_flight(procs, tmp_path, backend):  # noqa: F811
    port = free_ports(1, 17900, 17990)
    procs.mock(port, tmp_path)
    relay = PtyRelay(tmp_path / "ttyACM-fc", port)
    relay.start()
    try:
        cfg = _config(tmp_path)
        args = [*AGENT, "--sysid", "1", "--connect", f"{relay.path},115200", "--config", str(cfg),
                "--swarm", f"it-{uuid.uuid4().hex[:8]}", "--steps", "10", "--record", str(tmp_path / "rec"),
                "--log-format", "json", "--go", "now", "--backend", backend]
        proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        procs.procs.append(proc)
        agent = Agent(proc)
        agent.wait_for(lambda ev: len([e for e in ev if e.get("event") == "step"]) >= 2, 60)
        relay.pull()
        t_pull = time.monotonic()
        agent.wait_for(lambda ev: any(e.get("kind") == "heartbeat_lost" for e in ev), 10)
        time.sleep(max(0.0, 4.5 - (time.monotonic() - t_pull)))
        relay.plug()
        code = agent.wait(90)
    finally:
        relay.close()
    assert code == 0, (agent.phases(), agent.of("failsafe"), agent.of("exit"))
    phases = agent.phases()
    assert phases[phases.index("failsafe") + 1] == "swarming"  # resumed: still in control in GUIDED
    assert phases[-3:] == ["ending", "landing", "done"]
    assert [s["k"] for s in agent.of("step")] == list(range(10))
    assert any(e.get("message") == "autopilot heartbeat back: streams requested" for e in agent.of("info"))
    transport = agent.of("stats")[-1]["transport"]
    assert transport["errors"] >= 1 and transport["reopens"] >= 1
    assert transport["reopen_attempts"] <= 12  # backoff while the path dangled, never a busy loop
