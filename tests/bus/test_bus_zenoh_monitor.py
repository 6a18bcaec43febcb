"""The bus monitor (`python -m shiner_uav.bus`) over real Zenoh sessions on loopback: it hears, never
publishes, verifies with a keyring, and rejects bad arguments in one line."""

from __future__ import annotations

import asyncio
import subprocess
import sys
import time

from shiner_uav.bus import open_bus
from shiner_uav.bus.zenoh_bus import ZenohBus

from .zenoh_helpers import state, unique_swarm


def test_monitor_hears_a_publisher_and_never_publishes():
    import json

    swarm = unique_swarm()
    proc = subprocess.Popen(
        [sys.executable, "-m", "shiner_uav.bus", "--swarm", swarm, "--duration", "2.5", "--interval", "0.5", "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        async def main():
            bus = ZenohBus(swarm, 7)
            heard: list[str] = []
            bus.subscribe(lambda k, p: heard.append(k))
            try:
                deadline = time.monotonic() + 5
                seq = 0
                while proc.poll() is None and time.monotonic() < deadline:
                    seq += 1
                    bus.publish(state(7, seq))
                    await asyncio.sleep(0.05)
            finally:
                bus.close()
            assert heard == []  # the monitor is listen-only

        asyncio.run(main())
        out, err = proc.communicate(timeout=10)
    finally:
        proc.kill()
        proc.wait(timeout=10)
    assert proc.returncode == 0, err
    reports = [json.loads(line) for line in out.splitlines()]
    assert any(n["sysid"] == 7 and n["flight_state"] == "SWARMING" for r in reports for n in r["neighbours"])


def test_monitor_bad_arguments_are_one_line_errors():
    result = subprocess.run([sys.executable, "-m", "shiner_uav.bus", "--swarm", "a/b"],
                            capture_output=True, text=True, timeout=30)
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and "invalid swarm name" in result.stderr
    result = subprocess.run([sys.executable, "-m", "shiner_uav.bus", "--swarm", "ok", "--zenoh-config", "nope"],
                            capture_output=True, text=True, timeout=30)
    assert result.returncode == 2 and "unknown Zenoh profile 'nope'" in result.stderr


def test_monitor_with_a_keyring_verifies_and_counts(tmp_path):
    import json

    from shiner_uav.keys.keyring import Keyring

    swarm = unique_swarm()
    ring = Keyring.create(tmp_path / "ring", swarm, [7])
    proc = subprocess.Popen(
        [sys.executable, "-m", "shiner_uav.bus", "--swarm", swarm, "--duration", "2.5", "--interval", "0.5",
         "--json", "--keyring", str(ring.path)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        async def main():
            signed = open_bus("zenoh", swarm, 7, security=ring.bus_security(7))
            plain = ZenohBus(swarm, 8)
            try:
                deadline = time.monotonic() + 5
                seq = 0
                while proc.poll() is None and time.monotonic() < deadline:
                    seq += 1
                    signed.publish(state(7, seq))
                    plain.publish(state(8, seq))
                    await asyncio.sleep(0.05)
            finally:
                signed.close()
                plain.close()

        asyncio.run(main())
        out, err = proc.communicate(timeout=10)
    finally:
        proc.kill()
        proc.wait(timeout=10)
    assert proc.returncode == 0, err
    reports = [json.loads(line) for line in out.splitlines()]
    assert {n["sysid"] for r in reports for n in r["neighbours"]} == {7}
    assert reports[-1]["security"]["verified"] > 0 and reports[-1]["security"]["unsigned"] > 0
