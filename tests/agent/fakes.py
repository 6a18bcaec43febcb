"""Test doubles for the agent: a fake vehicle link that integrates commanded velocity exactly,
and a driver that moves a FakeClock while letting every task run.

FakeLink(boot_scale=1.0) behaves like ArduCopter 4.5.5 from a cold boot (the measured timeline
in shared/notes/autopilot-protocol.md, on the fake clock, times the scale): GLOBAL_POSITION_INT
at lat = lon = 0 until the EKF origin (19 s), GPS fix 0 until 9 s, EKF flags 0x0400 / 0x00a7 /
0x033f at 2.5 / 5 / 40 s, pre-arm healthy from 22 s, arming refused (FAILED + "PreArm: ...")
until the EKF uses GPS (40 s). `gps_lost = True` is a GPS loss as ArduPilot reports it: fix 0,
the EKF loses its absolute position (constant position mode), GLOBAL_POSITION_INT keeps coming
with frozen values.
"""

from __future__ import annotations

import asyncio
import math
from typing import Callable

import numpy as np

from shiner_uav.clock import FakeClock
from shiner_uav.core.geodesy import GeoPoint, ned_to_geodetic
from shiner_uav.link.base import CommandRejected, LinkError, VehicleState, is_arming_text, is_failsafe_text
from shiner_uav.link.modes import modes_match, normalise_mode
from shiner_uav.link.plausibility import PositionFilter

UNIX_BASE_S = 1_700_000_000.0
BOOT_GPS_FIX_S, BOOT_ORIGIN_S, BOOT_PREARM_S, BOOT_EKF_GPS_S = 9.0, 19.0, 22.0, 40.0


class FakeLink:
    """A vehicle on a fake clock. Position (swarm-frame NED) is integrated exactly: between two
    commands the velocity is constant, so each step's displacement is v * dt to float precision.

    ArduPilot-like: velocity setpoints act only in the control mode while armed and flying; a
    take-off climbs at climb_mps; LAND descends at 1 m/s and disarms on touchdown; a velocity
    setpoint older than guid_timeout_s is zeroed (the vehicle brakes).
    """

    def __init__(self, clock: FakeClock, ref: GeoPoint, *, autopilot: str = "ardupilot",
                 start_ned: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 brightness: Callable[[np.ndarray], float] | None = None,
                 armed: bool = False, mode: str | None = None, guid_timeout_s: float = 3.0,
                 climb_mps: float = 3.0, gps_fix: int = 3, boot_scale: float | None = None,
                 disarm_delay_s: float | None = None, system_time: bool = True, report_ekf: bool = True,
                 arm_after_ekf_s: float = 0.0) -> None:
        self.clock = clock
        self.ref = ref
        self.autopilot = autopilot
        self.control = "OFFBOARD" if autopilot == "px4" else "GUIDED"
        self.home_down_m = 0.0
        self.pos = np.array(start_ned, dtype=float)
        self.vel = np.zeros(3)
        self.armed = armed
        self.mode = mode or ("HOLD" if autopilot == "px4" else "STABILIZE")
        self.brightness = brightness or (lambda ne: float(np.hypot(*ne)))
        self.guid_timeout_s = guid_timeout_s
        self.climb_mps = climb_mps
        self.takeoff_target_down: float | None = None
        self.t_last = clock.now()
        self.last_setpoint_s: float | None = None
        self.sent: list[tuple[float, tuple[float, float, float]]] = []
        self.commands: list[tuple[str, object]] = []
        self.counters: dict[str, int] = {"messages": 0, "bad_packets": 0, "wrong_sysid": 0}
        # fault knobs
        self.silent = False  # no heartbeat (autopilot gone)
        self.streams_on = True  # the position stream the agent asked for (a rebooted ArduPilot forgets it)
        self.heartbeats_lost = False  # HEARTBEATs lost (packet loss) while the other messages still arrive
        self.position_frozen = False
        self.sensor_frozen = False
        self.sensor_stuck = False  # the value freezes but keeps coming (a stuck sensor)
        self.glitch_ne_m: tuple[float, float] | None = None  # reported position offset (a GPS glitch)
        self.glitch_flag = False  # the EKF flags the glitch (EKF_STATUS_REPORT 0x8000)
        self.position_filter = PositionFilter()  # as both real backends
        self._plausible: tuple[float, float] | None = None
        self.gps_fix = gps_fix
        self.battery_pct: float | None = 80.0
        self.reject: dict[str, int] = {}  # command name -> MAV_RESULT to refuse with
        self._hb_time = clock.now()
        self._heard_time = clock.now()
        self._pos_time = clock.now()
        self._sensor_time = clock.now()
        self._sensor_value = self.brightness(self.pos[:2])
        self.opened = False
        self.closed = False
        self.in_air = bool(armed and -self.pos[2] > 0.5)
        self.boot_t0 = clock.now()
        self.boot_scale = boot_scale
        self.gps_lost = False
        self.disarm_delay_s = disarm_delay_s  # ArduPilot DISARM_DELAY: armed on the ground, no take-off
        self.system_time = system_time  # SYSTEM_TIME with the true unix time (GPS time)
        self.command_latency_s: dict[str, list[float]] = {}  # command name -> seconds until each answer
        self.report_ekf = report_ekf  # False: an autopilot that sends no EKF report
        self.arm_after_ekf_s = arm_after_ekf_s  # real ArduPilot arms 1-4 s after "EKF3 IMU0 is using GPS"
        self.armed_on_ground_s: float | None = None
        self.statustexts: list[tuple[float, str]] = []
        self.auto_disarms = 0
        self.stream_requests: list[tuple[float, ...]] = []

    # -- the cold-boot timeline ---------------------------------------------------------
    def boot_s(self) -> float:
        """Seconds since boot divided by the scale (inf: booted long ago)."""
        if self.boot_scale is None:
            return float("inf")
        return (self.clock.now() - self.boot_t0) / self.boot_scale

    def _fix(self) -> int:
        if self.gps_lost:
            return 0
        return self.gps_fix if self.boot_s() >= BOOT_GPS_FIX_S else 0

    def ekf_flags(self) -> int:
        t = self.boot_s()
        if t < 2.5:
            return 0x0400
        if t < BOOT_EKF_GPS_S:
            return 0x00a7
        return 0x00af if self.gps_lost else 0x033f

    def ready_to_arm(self) -> bool:
        boot = self.boot_s()
        return (self.ekf_flags() & 0x10 != 0 and boot >= BOOT_PREARM_S
                and (self.boot_scale is None or boot >= BOOT_EKF_GPS_S + self.arm_after_ekf_s))

    def statustext(self, text: str) -> None:
        self.statustexts.append((self.clock.now(), text))

    def reboot(self, silent_s: float = 4.0) -> None:
        """The autopilot reboots: silent for silent_s, then back disarmed in its boot mode, on the
        ground (a vehicle in the air falls), its boot timeline starting again."""
        self._advance()
        self.silent = True
        self._reboot_at_s = self.clock.now() + silent_s

    def _come_back(self) -> None:
        self.silent = False
        self._reboot_at_s = None
        self.armed, self.in_air = False, False
        self.streams_on = self.autopilot == "px4"  # ArduPilot forgets the stream rates (PX4 streams by default)
        self.mode = "HOLD" if self.autopilot == "px4" else "STABILIZE"
        self.takeoff_target_down = None
        self.pos[2] = self.home_down_m
        self.vel[:] = 0.0
        self.boot_t0 = self.clock.now()

    # -- physics -------------------------------------------------------------------
    def _flying(self) -> bool:
        return self.armed and self.in_air

    def _advance(self) -> None:
        now = self.clock.now()
        if getattr(self, "_reboot_at_s", None) is not None and now >= self._reboot_at_s:
            self._come_back()
        dt = now - self.t_last
        if dt <= 0:
            return
        if self.takeoff_target_down is not None:
            climb_t = max(0.0, (self.pos[2] - self.takeoff_target_down) / self.climb_mps)
            self.pos[2] -= self.climb_mps * min(dt, climb_t)
            if dt >= climb_t:
                self.pos[2] = self.takeoff_target_down
                self.takeoff_target_down = None
                self.vel[:] = 0.0
            self.in_air = True
        elif self.mode == "LAND" and self._flying():
            descend_t = max(0.0, (self.home_down_m - self.pos[2]) / 1.0)
            self.pos[2] += 1.0 * min(dt, descend_t)
            if dt >= descend_t:
                self.pos[2] = self.home_down_m
                self.in_air = False
                self.armed = False
        elif self._flying() and modes_match(self.autopilot, self.control, self.mode):
            # the velocity target times out: brake at the timeout instant
            active = dt
            if self.last_setpoint_s is not None:
                remaining = self.last_setpoint_s + self.guid_timeout_s - self.t_last
                active = max(0.0, min(dt, remaining))
            self.pos += self.vel * active
            if active < dt:
                self.vel[:] = 0.0
        self.t_last = now
        if self.armed and not self.in_air and self.takeoff_target_down is None:
            if self.armed_on_ground_s is None:
                self.armed_on_ground_s = now
            elif self.disarm_delay_s is not None and now - self.armed_on_ground_s >= self.disarm_delay_s:
                self.armed = False
                self.auto_disarms += 1
                self.statustext("Disarming motors: auto disarm")
        if not self.armed or self.in_air:
            self.armed_on_ground_s = None
        if not self.position_frozen and self.streams_on and not self.silent:
            self._pos_time = now
        if not self.sensor_frozen and not self.silent:
            self._sensor_time = now
            if not self.sensor_stuck:
                self._sensor_value = self.brightness(self.pos[:2])
        if not self.silent:
            self._heard_time = now
            if not self.heartbeats_lost:
                self._hb_time = now

    # -- VehicleLink ----------------------------------------------------------------
    async def open(self) -> None:
        self.opened = True

    async def wait_heartbeat(self, timeout_s: float) -> None:
        if self.silent:
            await self.clock.sleep(timeout_s)
            raise LinkError("no HEARTBEAT")

    async def request_streams(self, rate_hz: float, status_rate_hz: float | None = None) -> None:
        self.commands.append(("request_streams", rate_hz))
        self.streams_on = True
        self.stream_requests.append((self.clock.now(), rate_hz, status_rate_hz or rate_hz))

    def state(self) -> VehicleState:
        self._advance()
        frozen = self.position_frozen or self.gps_lost
        if frozen:
            pos = getattr(self, "_frozen_pos", None)
            if pos is None:
                self._frozen_pos = pos = self.pos.copy()
        else:
            self._frozen_pos = None
            pos = self.pos
        now = self.clock.now()
        if self.boot_s() >= BOOT_ORIGIN_S:
            off = self.glitch_ne_m or (0.0, 0.0)
            lat, lon, alt = (float(x) for x in ned_to_geodetic(pos[0] + off[0], pos[1] + off[1], pos[2], self.ref))
        else:
            lat, lon, alt = 0.0, 0.0, -0.02  # what ArduPilot sends before its EKF has an origin
        if self.position_filter.offer(lat, lon, float(self.vel[0]), float(self.vel[1]), now) or self._plausible is None:
            self._plausible = (lat, lon)
        lat, lon = self._plausible
        fix = self._fix()
        text_t, text = self.statustexts[-1] if self.statustexts else (None, "")
        arming = [(t, x) for t, x in self.statustexts if is_arming_text(x)]
        failsafe = [(t, x) for t, x in self.statustexts if not is_arming_text(x) and is_failsafe_text(x)]
        boot = self.boot_s()
        return VehicleState(
            heartbeat_time_s=self._hb_time, autopilot_heard_s=self._heard_time, autopilot=self.autopilot, mode=self.mode, armed=self.armed,
            in_air=self.in_air, gps_fix_type=fix, gps_satellites=12 if fix >= 3 else 0, gps_time_s=now,
            ekf_flags=(self.ekf_flags() | (0x8000 if self.glitch_flag else 0)) if self.report_ekf else None, ekf_time_s=now if self.report_ekf else None,
            prearm_ok=boot >= BOOT_PREARM_S and not self.gps_lost, sys_status_time_s=now,
            statustext=text, statustext_time_s=text_t,
            arming_text=arming[-1][1] if arming else "", arming_text_time_s=arming[-1][0] if arming else None,
            failsafe_text=failsafe[-1][1] if failsafe else "", failsafe_text_time_s=failsafe[-1][0] if failsafe else None,
            system_time_unix_s=UNIX_BASE_S + now if self.system_time and boot >= BOOT_GPS_FIX_S else None,
            system_time_rx_s=now if self.system_time and boot >= BOOT_GPS_FIX_S else None,
            position_time_s=self._pos_time, position_jump_since_s=self.position_filter.since_s,
            position_jump_m=self.position_filter.jump_m, lat_deg=lat, lon_deg=lon, alt_amsl_m=alt,
            relative_alt_m=float(self.home_down_m - pos[2]),
            vn_mps=float(self.vel[0]), ve_mps=float(self.vel[1]), vd_mps=float(self.vel[2]),
            battery_remaining_pct=self.battery_pct, battery_voltage_v=15.0,
            sensor_value=self._sensor_value, sensor_time_s=self._sensor_time)

    async def _command(self, name: str, arg: object = None) -> None:
        self._advance()
        self.commands.append((name, arg))
        await asyncio.sleep(0)
        if self.command_latency_s.get(name):
            await self.clock.sleep(self.command_latency_s[name].pop(0))  # a slow ACK (a CPU-starved link)
            self._advance()
        if self.silent:
            raise CommandRejected(0, -1, f"{name}: no answer")
        if name in self.reject:
            raise CommandRejected(0, self.reject[name], name)

    async def take_control(self) -> None:
        await self._command("take_control")
        self.mode = self.control

    async def set_mode(self, mode: str) -> None:
        await self._command("set_mode", mode)
        mode = normalise_mode(mode)
        if mode == "HOLD" and self.autopilot != "px4":
            mode = "LOITER"
        self.set_mode_by_pilot(mode)

    def set_mode_by_pilot(self, mode: str) -> None:
        """Someone else (an RC pilot, a GCS) switches the mode."""
        self._advance()
        self.mode = mode
        self.vel[:] = 0.0
        if mode != "LAND":
            self.takeoff_target_down = None

    async def arm(self) -> None:
        await self._command("arm")
        if not self.ready_to_arm():
            self.statustext("PreArm: Need Position Estimate")
            raise CommandRejected(400, 4, "arm")
        self.armed = True

    async def disarm(self) -> None:
        await self._command("disarm")
        self.armed = False

    async def takeoff(self, relative_alt_m: float) -> None:
        await self._command("takeoff", relative_alt_m)
        if not (self.armed and modes_match(self.autopilot, self.control, self.mode)):
            raise CommandRejected(22, 4, "takeoff")
        self.takeoff_target_down = self.home_down_m - relative_alt_m
        self.in_air = True

    def send_velocity_ned(self, vn_mps: float, ve_mps: float, vd_mps: float) -> None:
        self._advance()
        self.sent.append((self.clock.now(), (vn_mps, ve_mps, vd_mps)))
        if not modes_match(self.autopilot, self.control, self.mode):
            return  # ignored outside the control mode (ArduPilot: silently)
        self.last_setpoint_s = self.clock.now()
        if self.takeoff_target_down is not None:
            if self.autopilot == "px4" or -self.pos[2] < 0.5:
                return  # still on the ground: the take-off goes on
            self.takeoff_target_down = None  # ArduPilot: a velocity target ends a GUIDED take-off
        if self.armed and (self.in_air or vd_mps < 0):
            self.in_air = True
            self.vel = np.array([vn_mps, ve_mps, vd_mps], dtype=float)

    async def close(self) -> None:
        self.closed = True


async def drive(clock: FakeClock, seconds: float, tick_s: float = 0.01, until: Callable[[], bool] | None = None,
                yields: int = 30) -> None:
    """Advance the fake clock in ticks, letting every task run to quiescence between ticks."""
    end = clock.now() + seconds
    while clock.now() < end - 1e-12:
        for _ in range(yields):
            await asyncio.sleep(0)
        if until is not None and until():
            return
        clock.advance(min(tick_s, end - clock.now()))
    for _ in range(yields):
        await asyncio.sleep(0)


def unix_of(clock: FakeClock, offset_s: float = 0.0) -> Callable[[], float]:
    """A unix clock that moves with the fake clock (offset_s off the true time)."""
    return lambda: UNIX_BASE_S + offset_s + clock.now()


def close_to(a: float, b: float, tol: float = 1e-6) -> bool:
    return math.isclose(a, b, abs_tol=tol)
