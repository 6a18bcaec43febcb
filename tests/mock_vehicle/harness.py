"""A fake-clock harness around one sans-IO Autopilot, talking real MAVLink bytes."""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mock_vehicle.autopilot import Autopilot
from mock_vehicle.faults import VehicleFaults
from mock_vehicle.physics import Fleet
from shiner_uav.core.geodesy import GeoPoint

ORIGIN = GeoPoint(lat_deg=-35.363261, lon_deg=149.165230, alt_m=584.0)
NAN = math.nan
UNIX_OFFSET_S = 1_800_000_000.0  # the fake clock's unix time at t = 0
FAST_BOOT = 0.01  # MOCK_BOOT_SCALE for tests that do not exercise the boot: ArduPilot uses GPS at 0.4 s
# the stream set a companion typically asks for, Hz (msg id -> rate)
STREAMS_HZ = {1: 1.0, 2: 1.0, 24: 2.0, 30: 4.0, 32: 5.0, 33: 5.0, 74: 2.0, 147: 1.0, 245: 1.0, 242: 0.5, 193: 1.0}


class Harness:
    """One vehicle on a fake clock; a GCS (255/190) sends it encoded messages."""

    def __init__(
        self,
        flavour: str = "ardupilot",
        params: dict[str, float] | None = None,
        spawn_ne_m: tuple[float, float] = (0.0, 0.0),
        field: Callable[[float, float], float] | None = None,
        faults: VehicleFaults | None = None,
        sysid: int = 1,
        ready: bool = True,
        links: tuple[int, ...] = (0,),
    ) -> None:
        """ready: advance the clock until the EKF uses the GPS (boot at MOCK_BOOT_SCALE FAST_BOOT unless given)."""
        self.fleet = Fleet(np.array([[spawn_ne_m[0], spawn_ne_m[1], 0.0]]))
        merged = {"MOCK_BOOT_SCALE": FAST_BOOT}
        merged.update(params or {})
        self.ap = Autopilot(sysid, flavour, self.fleet.body(0), ORIGIN, params=merged, field=field, faults=faults,
                            start_s=0.0, links=links, unix_time_offset_s=UNIX_OFFSET_S)
        self.sysid = sysid
        self.t = 0.0
        self.gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.out: list[tuple[int | None, Any]] = []
        self.tick()
        if ready:
            assert self.run_until(lambda: self.ap.estimator.using_gps and self.ap.home_ned is not None, 120)

    def stream(self, rates_hz: dict[int, float] | None = None, link_id: int = 0) -> None:
        """SET_MESSAGE_INTERVAL for each message (default STREAMS_HZ), as a companion asks."""
        for msg_id, hz in (rates_hz or STREAMS_HZ).items():
            reply = self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz, link_id=link_id)
            assert reply == mavlink.MAV_RESULT_ACCEPTED, msg_id

    # -- time --
    def tick(self) -> list[tuple[int | None, Any]]:
        """Tick once at the current time; remember the output."""
        out = self.ap.tick(self.t)
        self.out.extend(out)
        return out

    def run(self, seconds: float, dt: float = 0.02, every: Callable[[], None] | None = None, every_s: float = 0.1) -> None:
        """Advance the fake clock, ticking every dt; call `every` each every_s."""
        end = self.t + seconds
        next_call = self.t
        while self.t < end - 1e-9:
            if every is not None and self.t >= next_call - 1e-9:
                every()
                next_call += every_s
            self.t = round(self.t + dt, 9)
            self.tick()

    def run_until(self, predicate: Callable[[], bool], timeout_s: float, dt: float = 0.02) -> bool:
        """Advance until predicate() holds; False on timeout."""
        end = self.t + timeout_s
        while self.t < end:
            if predicate():
                return True
            self.t = round(self.t + dt, 9)
            self.tick()
        return predicate()

    # -- input --
    def send(self, msg: Any, src: tuple[int, int] = (255, 190), link_id: int = 0) -> list[Any]:
        """Encode msg as src, decode it as the vehicle would, deliver; returns the replies."""
        self.gcs.srcSystem, self.gcs.srcComponent = src
        buf = msg.pack(self.gcs)
        self.gcs.seq = (self.gcs.seq + 1) % 256
        decoded = mavlink.MAVLink(None).decode(bytearray(buf))
        self.ap.receive(decoded, self.t, link_id)
        replies = self.ap.outbox
        self.ap.outbox = []
        self.out.extend(replies)
        return [m for _, m in replies]

    def command(self, command: int, *params: float, src: tuple[int, int] = (255, 190), target: int | None = None,
                link_id: int = 0) -> int | None:
        """COMMAND_LONG; returns the ACK result (None if no ACK)."""
        p = list(params) + [0.0] * (7 - len(params))
        msg = mavlink.MAVLink_command_long_message(self.sysid if target is None else target, 1, command, 0, *p)
        for reply in self.send(msg, src=src, link_id=link_id):
            if reply.get_type() == "COMMAND_ACK" and reply.command == command:
                return reply.result
        return None

    def velocity(self, vn: float, ve: float, vd: float, mask: int = 3527, frame: int = 1) -> list[Any]:
        """SET_POSITION_TARGET_LOCAL_NED velocity setpoint."""
        return self.send(mavlink.MAVLink_set_position_target_local_ned_message(
            0, self.sysid, 1, frame, mask, 0, 0, 0, vn, ve, vd, 0, 0, 0, 0, 0))

    def position(self, n: float, e: float, d: float, mask: int = 3576, frame: int = 1) -> list[Any]:
        """SET_POSITION_TARGET_LOCAL_NED position setpoint."""
        return self.send(mavlink.MAVLink_set_position_target_local_ned_message(
            0, self.sysid, 1, frame, mask, n, e, d, 0, 0, 0, 0, 0, 0, 0, 0))

    # -- flows --
    def guided_takeoff(self, alt_m: float = 10.0) -> None:
        """ArduPilot: GUIDED, arm, take off and wait until at altitude."""
        assert self.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4) == mavlink.MAV_RESULT_ACCEPTED
        assert self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
        assert self.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m) == mavlink.MAV_RESULT_ACCEPTED
        assert self.run_until(lambda: abs(self.alt_m() - alt_m) < 0.2 and self.ap.landed_state() == mavlink.MAV_LANDED_STATE_IN_AIR, 30)

    # -- output inspection --
    def messages(self, mtype: str, link_id: int | None = None) -> list[Any]:
        """Every output message of a type so far (on link_id, broadcasts included; None: any link)."""
        return [m for lid, m in self.out if m.get_type() == mtype and (link_id is None or lid in (None, link_id))]

    def clear(self) -> None:
        """Forget the output so far."""
        self.out.clear()

    def texts(self) -> list[str]:
        """STATUSTEXT texts so far."""
        return [m.text for m in self.messages("STATUSTEXT")]

    def events(self) -> list[str]:
        """Event names so far."""
        return [e.event for e in self.ap.events]

    def alt_m(self) -> float:
        """True height above the spawn point, m."""
        return -self.ap.body.position_ned_m[2]

    def ned(self) -> tuple[float, float, float]:
        """True position, m."""
        return self.ap.body.position_ned_m

    def speed_mps(self) -> float:
        """True horizontal speed, m/s."""
        vn, ve, _ = self.ap.body.velocity_ned_mps
        return math.hypot(vn, ve)
