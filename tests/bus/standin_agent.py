"""A stand-in for one agent's bus side (what shiner-uav agent does with the bus), for the fuzz
and attack tests: `python tests/bus/standin_agent.py SWARM SYSID DURATION_S [KEYRING]`.

Publishes a moving state at 5 Hz and a status at 1 Hz, keeps a NeighbourTable of what it
hears (through the security layer when a keyring is given), acknowledges commands, and at
each 1 Hz "step" records which neighbours it would use. Prints "ready" once its bus is open
and one JSON line at the end: its counters and the sysids it ever used.
"""

from __future__ import annotations

import asyncio
import json
import math
import sys
import time

from shiner_uav.bus import open_bus
from shiner_uav.bus.endpoints import DroneEndpoint
from shiner_uav.bus.messages import make_status
from shiner_uav.bus.neighbours import NeighbourTable
from shiner_uav.bus.wire import WIRE_VERSION, FlightState, StateMessage, encode_state


async def main(swarm: str, sysid: int, duration_s: float, keyring: str | None) -> None:
    security = None
    if keyring:
        from shiner_uav.keys.keyring import Keyring

        security = Keyring.open(keyring).bus_security(sysid)
    bus = open_bus("zenoh", swarm, sysid, security=security)
    table = NeighbourTable(sysid, staleness_s=2.0)
    bus.subscribe(lambda k, p: table.offer(k, p, time.monotonic(), time.time()))
    endpoint = DroneEndpoint(bus, swarm, sysid)
    commands: list[str] = []
    endpoint.on_command(lambda cmd: (commands.append(cmd.kind), endpoint.acknowledge(cmd, True, "ok", "swarming")))
    used: set[int] = set()
    print("ready", flush=True)
    t0 = time.monotonic()
    k = 0
    try:
        while time.monotonic() - t0 < duration_s:
            t = time.monotonic() - t0
            n, e = 10.0 * math.cos(0.2 * t) + sysid, 10.0 * math.sin(0.2 * t)
            bus.publish(encode_state(StateMessage(WIRE_VERSION, sysid, k, time.time(), n, e, -20.0, 0.1, 0.2, 0.0,
                                                  3.0, FlightState.SWARMING)))
            if k % 5 == 0:
                endpoint.publish_status(make_status(sysid, k, time.time(), "swarming", FlightState.SWARMING,
                                                    neighbours=len(table.fresh(time.monotonic()))))
                used.update(nb.sysid for nb in table.fresh(time.monotonic()))
            k += 1
            await asyncio.sleep(0.2)
    finally:
        bus.close()
    print(json.dumps({"sysid": sysid, "used": sorted(used), "table": table.counters, "bus": bus.counters,
                      "endpoint": endpoint.counters, "commands": commands}), flush=True)


if __name__ == "__main__":
    asyncio.run(main(sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), sys.argv[4] if len(sys.argv) > 4 else None))
