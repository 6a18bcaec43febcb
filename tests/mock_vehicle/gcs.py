"""A small pymavlink ground station over a UDP socket, for the integration tests."""

from __future__ import annotations

import math
import socket
import time
from typing import Any, Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink


class Gcs:
    """Talks to one vehicle at 127.0.0.1:port as system 255, component 190."""

    def __init__(self, port: int, sysid: int = 1) -> None:
        self.sysid = sysid
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.connect(("127.0.0.1", port))
        self.sock.setblocking(False)
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.mav.robust_parsing = True
        self.latest: dict[str, Any] = {}
        self.counts: dict[str, int] = {}
        self.acks: list[Any] = []
        self.texts: list[str] = []

    def close(self) -> None:
        self.sock.close()

    def send(self, msg: Any) -> None:
        try:
            self.sock.send(msg.pack(self.mav))
        except ConnectionRefusedError:
            pass
        self.mav.seq = (self.mav.seq + 1) % 256

    def heartbeat(self) -> None:
        self.send(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))

    def pump(self) -> None:
        """Read everything waiting."""
        while True:
            try:
                data = self.sock.recv(65535)
            except (BlockingIOError, ConnectionRefusedError):
                return
            for m in self.mav.parse_buffer(data) or []:
                mtype = m.get_type()
                if m.get_srcSystem() != self.sysid:
                    continue
                self.latest[mtype] = m
                self.counts[mtype] = self.counts.get(mtype, 0) + 1
                if mtype == "COMMAND_ACK":
                    self.acks.append(m)
                elif mtype == "STATUSTEXT":
                    self.texts.append(m.text)

    def wait(self, pred: Callable[[], bool], timeout_s: float, every: Callable[[], None] | None = None, period_s: float = 0.1) -> bool:
        """Pump until pred() holds, calling every() each period_s; False on timeout."""
        deadline = time.monotonic() + timeout_s
        next_call = 0.0
        while time.monotonic() < deadline:
            self.pump()
            if pred():
                return True
            now = time.monotonic()
            if every is not None and now >= next_call:
                every()
                next_call = now + period_s
            time.sleep(0.01)
        self.pump()
        return pred()

    def command(self, command: int, *params: float, timeout_s: float = 3.0) -> int | None:
        """COMMAND_LONG with resends every 0.5 s until the ACK; returns its result."""
        p = list(params) + [0.0] * (7 - len(params))
        self.acks.clear()
        msg = mavlink.MAVLink_command_long_message(self.sysid, 1, command, 0, *p)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.send(msg)
            if self.wait(lambda: any(a.command == command for a in self.acks), 0.5):
                return [a for a in self.acks if a.command == command][-1].result
        return None

    def request_streams(self, rates_hz: dict[int, float] | None = None) -> None:
        """SET_MESSAGE_INTERVAL for the usual companion set (ArduPilot streams nothing unasked)."""
        rates = rates_hz or {1: 2.0, 24: 2.0, 32: 10.0, 33: 10.0, 193: 2.0, 245: 1.0}
        for msg_id, hz in rates.items():
            assert self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz) == mavlink.MAV_RESULT_ACCEPTED

    def ekf_uses_gps(self) -> bool:
        """EKF_STATUS_REPORT says horizontal absolute position (0x10) and GPS_RAW_INT a 3-D fix."""
        ekf, gps = self.latest.get("EKF_STATUS_REPORT"), self.latest.get("GPS_RAW_INT")
        return bool(ekf and ekf.flags & 0x10 and gps and gps.fix_type >= 3)

    def velocity(self, vn: float, ve: float, vd: float) -> None:
        self.send(mavlink.MAVLink_set_position_target_local_ned_message(
            0, self.sysid, 1, mavlink.MAV_FRAME_LOCAL_NED, 3527, 0, 0, 0, vn, ve, vd, 0, 0, 0, 0, 0))

    # -- state from the latest messages --
    def armed(self) -> bool:
        hb = self.latest.get("HEARTBEAT")
        return bool(hb and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    def rel_alt_m(self) -> float:
        gpi = self.latest.get("GLOBAL_POSITION_INT")
        return gpi.relative_alt / 1000.0 if gpi else math.nan

    def local(self) -> tuple[float, float, float]:
        lp = self.latest.get("LOCAL_POSITION_NED")
        return (lp.x, lp.y, lp.z) if lp else (math.nan, math.nan, math.nan)

    def speed_mps(self) -> float:
        lp = self.latest.get("LOCAL_POSITION_NED")
        return math.hypot(lp.vx, lp.vy) if lp else math.nan
