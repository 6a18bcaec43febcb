"""A scripted fake autopilot for link tests: pymavlink codec over real UDP loopback, in-process.

It binds a UDP port (the link connects with udpout:127.0.0.1:PORT), answers HEARTBEAT,
COMMAND_LONG (SET_MESSAGE_INTERVAL, DO_SET_MODE, arm, take-off, land) and REQUEST_DATA_STREAM,
and streams telemetry at the asked rates. Tests script it through its attributes and
``send()`` / ``send_raw()``; everything it heard is in ``received``.

With ``boot_scale`` it follows ArduCopter 4.5's cold boot (shared/notes/autopilot-protocol.md),
every time multiplied by the scale: GLOBAL_POSITION_INT with lat = lon = 0 until the EKF origin
(19 s), GPS_RAW_INT fix 0 until 9 s, EKF_STATUS_REPORT 0x0400 / 0x00a7 / 0x033f at 2.5 / 5 / 40 s,
SYS_STATUS pre-arm healthy from 22 s, arming refused (FAILED + "PreArm: ...") until 40 s.
``gps_lost = True`` drops the fix and the EKF's absolute position while GLOBAL_POSITION_INT
keeps coming with frozen values, as ArduPilot does.
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from shiner_uav.link import modes

ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED


@dataclass
class FakeConfig:
    sysid: int = 1
    flavour: str = "ardupilot"
    heartbeat_period_s: float = 0.2
    # SET_MESSAGE_INTERVAL: "accept" | "unsupported" | "ignore" (no ACK at all)
    message_interval: str = "accept"
    ack_target_system: int | None = None  # None: the sender; set to e.g. 255 to misaddress ACKs
    ignore_commands: set[int] = field(default_factory=set)
    reject_commands: dict[int, int] = field(default_factory=dict)  # command -> MAV_RESULT
    apply_mode: bool = True  # reflect DO_SET_MODE in the HEARTBEAT
    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_amsl_m: float = 488.0
    sensor_name: str = "LIGHT"
    sensor_value: float = 0.25
    boot_scale: float | None = None  # None: ready at once; else the ArduPilot cold boot times this
    boot_hold_s: float | None = None  # the boot timeline stops here (real-timeline s) until release_boot()


# ArduCopter 4.5.5 cold boot (s): GPS fix, EKF origin, pre-arm healthy, EKF using GPS
BOOT_GPS_FIX_S, BOOT_ORIGIN_S, BOOT_PREARM_S, BOOT_EKF_GPS_S = 9.0, 19.0, 22.0, 40.0
PREARM_BIT = mavlink2.MAV_SYS_STATUS_PREARM_CHECK


class FakeAutopilot(asyncio.DatagramProtocol):
    """One fake vehicle on 127.0.0.1:port."""

    def __init__(self, port: int, config: FakeConfig | None = None) -> None:
        self.port = port
        self.cfg = config or FakeConfig()
        self.mav = mavlink2.MAVLink(self, srcSystem=self.cfg.sysid, srcComponent=1)
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True
        self.transport: asyncio.DatagramTransport | None = None
        self.peer: tuple | None = None
        self.received: list[Any] = []
        self.commands: list[Any] = []
        self.intervals: dict[int, float] = {}  # message id -> interval s
        self.data_streams: dict[int, int] = {}  # group -> rate Hz
        self.params: dict[str, float] = {}
        self.armed = False
        self.landed = True
        self.rel_alt_m = 0.0
        self.velocity = (0.0, 0.0, 0.0)
        if self.cfg.flavour == "px4":
            self.custom_mode = modes.px4_custom_mode(modes.PX4_MAIN_POSCTL)
        else:
            self.custom_mode = modes.ARDUCOPTER_NUMBERS["STABILIZE"]
        self.send_heartbeats = True
        self.gps_lost = False
        self._frozen: tuple | None = None
        self._boot_t0 = time.monotonic()
        self._boot_hold_s = self.cfg.boot_hold_s
        self._tasks: list[asyncio.Task] = []

    # ------------------------------------------------------------ boot timeline
    def boot_s(self) -> float:
        """Seconds since boot, divided by the boot scale (so comparable with the real timeline)."""
        scale = self.cfg.boot_scale
        if scale is None:
            return float("inf")
        t = (time.monotonic() - self._boot_t0) / scale
        return t if self._boot_hold_s is None else min(t, self._boot_hold_s)

    def release_boot(self) -> None:
        """Let a boot held at `boot_hold_s` run on from where it stopped (a test's slow set-up
        then never eats the early part of the timeline)."""
        if self._boot_hold_s is not None and self.cfg.boot_scale is not None:
            held = self.boot_s()
            self._boot_t0 = time.monotonic() - held * self.cfg.boot_scale
        self._boot_hold_s = None

    def gps_fix(self) -> bool:
        return not self.gps_lost and self.boot_s() >= BOOT_GPS_FIX_S

    def origin_set(self) -> bool:
        return self.boot_s() >= BOOT_ORIGIN_S

    def ekf_flags(self) -> int:
        t = self.boot_s()
        if t < 2.5:
            return 0x0400
        if t < BOOT_EKF_GPS_S:
            return 0x00a7
        return 0x00af if self.gps_lost else 0x033f  # GPS lost: no absolute position, const_pos_mode

    def ready_to_arm(self) -> bool:
        return self.ekf_flags() & 0x10 != 0 and self.boot_s() >= BOOT_PREARM_S

    # pymavlink writes packed packets here
    def write(self, data: bytes) -> None:
        if self.transport is not None and self.peer is not None:
            self.transport.sendto(data, self.peer)

    async def start(self) -> "FakeAutopilot":
        loop = asyncio.get_running_loop()
        self._boot_t0 = time.monotonic()
        self.transport, _ = await loop.create_datagram_endpoint(lambda: self, local_addr=("127.0.0.1", self.port))
        self._tasks.append(asyncio.ensure_future(self._heartbeats()))
        self._tasks.append(asyncio.ensure_future(self._streams()))
        return self

    async def stop(self) -> None:
        for task in self._tasks:
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        if self.transport is not None:
            self.transport.close()

    async def __aenter__(self) -> "FakeAutopilot":
        return await self.start()

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    # ------------------------------------------------------------ output
    def send(self, msg: Any, sysid: int | None = None, compid: int = 1) -> None:
        """Send a message, optionally as another system/component."""
        if sysid is None and compid == 1:
            self.mav.send(msg)
            return
        other = mavlink2.MAVLink(self, srcSystem=sysid if sysid is not None else self.cfg.sysid, srcComponent=compid)
        other.send(msg)

    def send_raw(self, data: bytes) -> None:
        self.write(data)

    def heartbeat(self) -> Any:
        autopilot = mavlink2.MAV_AUTOPILOT_PX4 if self.cfg.flavour == "px4" else mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA
        base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        return mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_QUADROTOR, autopilot, base, self.custom_mode,
                                                  mavlink2.MAV_STATE_STANDBY, 3)

    def global_position(self) -> Any:
        c = self.cfg
        vn, ve, vd = self.velocity
        if not self.origin_set():
            values: tuple = (0, 0, -20, 0, 0, 0, 0)  # what ArduPilot sends before the EKF origin
        else:
            values = (int(c.lat_deg * 1e7), int(c.lon_deg * 1e7), int((c.alt_amsl_m + self.rel_alt_m) * 1000),
                      int(self.rel_alt_m * 1000), int(vn * 100), int(ve * 100), int(vd * 100))
        if self.gps_lost:
            self._frozen = self._frozen or values  # the estimate stops: the same values keep coming
            values = self._frozen
        else:
            self._frozen = None
        return mavlink2.MAVLink_global_position_int_message(0, *values, 0)

    def telemetry(self, msg_id: int) -> Any | None:
        c = self.cfg
        if msg_id == mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            return self.global_position()
        if msg_id == mavlink2.MAVLINK_MSG_ID_SYS_STATUS:
            health = PREARM_BIT if self.boot_s() >= BOOT_PREARM_S and not self.gps_lost else 0
            return mavlink2.MAVLink_sys_status_message(PREARM_BIT, PREARM_BIT, health, 500, 12600, -1, 87,
                                                       0, 0, 0, 0, 0, 0)
        if msg_id == mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT:
            fix, sats = (3, 12) if self.gps_fix() else (0, 0)
            return mavlink2.MAVLink_gps_raw_int_message(0, fix, int(c.lat_deg * 1e7), int(c.lon_deg * 1e7),
                                                        int(c.alt_amsl_m * 1000), 80, 120, 0, 0, sats)
        if msg_id == mavlink2.MAVLINK_MSG_ID_BATTERY_STATUS:
            return mavlink2.MAVLink_battery_status_message(0, 0, 0, 2500, [4200, 4200, 4200] + [65535] * 7,
                                                           -1, -1, -1, 87)
        if msg_id == mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            landed = mavlink2.MAV_LANDED_STATE_ON_GROUND if self.landed else mavlink2.MAV_LANDED_STATE_IN_AIR
            return mavlink2.MAVLink_extended_sys_state_message(0, landed)
        if msg_id == mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME:
            unix_us = int(time.time() * 1e6) if self.boot_s() >= BOOT_GPS_FIX_S else 0  # GPS time
            return mavlink2.MAVLink_system_time_message(unix_us, 0)
        if msg_id == mavlink2.MAVLINK_MSG_ID_EKF_STATUS_REPORT and c.flavour != "px4":
            return mavlink2.MAVLink_ekf_status_report_message(self.ekf_flags(), 0.1, 0.1, 0.1, 0.1, 0.0)
        if msg_id == mavlink2.MAVLINK_MSG_ID_ESTIMATOR_STATUS and c.flavour == "px4":
            return mavlink2.MAVLink_estimator_status_message(0, self.ekf_flags() & 0x3ff, 0.1, 0.1, 0.1, 0.1,
                                                             0.1, 0.1, 1.0, 1.0)
        return None

    def statustext(self, text: str, severity: int = mavlink2.MAV_SEVERITY_CRITICAL) -> None:
        self.send(mavlink2.MAVLink_statustext_message(severity, text.encode()[:50]))

    def ack(self, command: int, result: int, to: Any) -> None:
        target = self.cfg.ack_target_system if self.cfg.ack_target_system is not None else to.get_srcSystem()
        self.send(mavlink2.MAVLink_command_ack_message(command, result, 0, 0, target, to.get_srcComponent()))

    async def _heartbeats(self) -> None:
        while True:
            if self.send_heartbeats and self.peer is not None:
                self.send(self.heartbeat())
                self.send(mavlink2.MAVLink_named_value_float_message(0, self.cfg.sensor_name.encode(),
                                                                     self.cfg.sensor_value))
            await asyncio.sleep(self.cfg.heartbeat_period_s)

    async def _streams(self) -> None:
        tick_s = 0.02
        elapsed = 0.0
        groups = {
            mavlink2.MAV_DATA_STREAM_POSITION: [mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT],
            mavlink2.MAV_DATA_STREAM_EXTENDED_STATUS: [mavlink2.MAVLINK_MSG_ID_SYS_STATUS,
                                                       mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT,
                                                       mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE],
            mavlink2.MAV_DATA_STREAM_EXTRA3: [mavlink2.MAVLINK_MSG_ID_BATTERY_STATUS, mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME,
                                              mavlink2.MAVLINK_MSG_ID_EKF_STATUS_REPORT],
        }
        while True:
            await asyncio.sleep(tick_s)
            before, elapsed = elapsed, elapsed + tick_s
            due: set[int] = set()
            for msg_id, interval in self.intervals.items():
                if interval > 0 and int(elapsed / interval) != int(before / interval):
                    due.add(msg_id)
            for group, rate in self.data_streams.items():
                if rate > 0 and int(elapsed * rate) != int(before * rate):
                    due.update(groups.get(group, []))
            for msg_id in sorted(due):
                msg = self.telemetry(msg_id)
                if msg is not None:
                    self.send(msg)

    # ------------------------------------------------------------ input
    def datagram_received(self, data: bytes, addr: tuple) -> None:
        self.peer = addr
        for msg in self.parser.parse_buffer(data) or []:
            if msg.get_type() == "BAD_DATA":
                continue
            self.received.append(msg)
            self._handle(msg)

    def _handle(self, msg: Any) -> None:
        mtype = msg.get_type()
        if mtype == "SET_POSITION_TARGET_LOCAL_NED":
            self.velocity = (msg.vx, msg.vy, msg.vz)
        elif mtype == "REQUEST_DATA_STREAM":
            self.data_streams[msg.req_stream_id] = msg.req_message_rate if msg.start_stop else 0
        elif mtype == "PARAM_SET":
            name = msg.param_id.rstrip("\x00")
            self.params[name] = msg.param_value
            self.send(mavlink2.MAVLink_param_value_message(name.encode(), msg.param_value, msg.param_type,
                                                           len(self.params), 0))
        elif mtype == "COMMAND_LONG":
            self.commands.append(msg)
            self._command(msg)

    def _command(self, msg: Any) -> None:
        cmd = msg.command
        if cmd in self.cfg.ignore_commands:
            return
        if cmd in self.cfg.reject_commands:
            self.ack(cmd, self.cfg.reject_commands[cmd], msg)
            return
        if cmd == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL:
            if self.cfg.message_interval == "ignore":
                return
            if self.cfg.message_interval == "unsupported":
                self.ack(cmd, mavlink2.MAV_RESULT_UNSUPPORTED, msg)
                return
            self.intervals[int(msg.param1)] = msg.param2 * 1e-6
            self.ack(cmd, ACCEPTED, msg)
        elif cmd == mavlink2.MAV_CMD_DO_SET_MODE:
            if self.cfg.flavour == "px4":
                custom = modes.px4_custom_mode(int(msg.param2), int(msg.param3))
            else:
                custom = int(msg.param2)
            if self.cfg.apply_mode:
                self.custom_mode = custom
            self.ack(cmd, ACCEPTED, msg)
        elif cmd == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
            if msg.param1 == 1 and not self.ready_to_arm():
                self.statustext("PreArm: Need Position Estimate")
                self.ack(cmd, mavlink2.MAV_RESULT_FAILED, msg)
                return
            self.armed = msg.param1 == 1
            self.ack(cmd, ACCEPTED, msg)
        elif cmd == mavlink2.MAV_CMD_NAV_TAKEOFF:
            if not self.armed:
                self.ack(cmd, mavlink2.MAV_RESULT_FAILED, msg)
                return
            self.landed = False
            self.ack(cmd, ACCEPTED, msg)
        elif cmd in (mavlink2.MAV_CMD_NAV_LAND, mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH):
            land = cmd == mavlink2.MAV_CMD_NAV_LAND
            if self.cfg.flavour == "px4":
                self.custom_mode = modes.px4_custom_mode(modes.PX4_MAIN_AUTO, 6 if land else 5)
            else:
                self.custom_mode = modes.ARDUCOPTER_NUMBERS["LAND" if land else "RTL"]
            self.ack(cmd, ACCEPTED, msg)
        else:
            self.ack(cmd, mavlink2.MAV_RESULT_UNSUPPORTED, msg)
