"""Sans-IO autopilot core: decoded MAVLink messages and the time in, messages out.

`Autopilot.receive(msg, now_s, link_id)` handles one decoded pymavlink message (replies
go to the outbox addressed to that link); `Autopilot.tick(now_s)` advances the vehicle
(boot timeline, estimator, control, battery, monitors, streams) and returns the outbox
as a list of `(link_id | None, message)`, None meaning every link. No sockets, no
sleeping, no clock of its own: `now_s` is whatever monotonic time the caller uses, and
the unix time (SYSTEM_TIME) is `now_s + unix_time_offset_s`.

Behaviour follows ArduCopter 4.5 (flavour "ardupilot", ardupilot.py) or PX4 1.14
multicopter (flavour "px4", px4.py); see mock_vehicle/README.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mock_vehicle import inbox, power, telemetry
from mock_vehicle.ardupilot import ArduPilotFlavour
from mock_vehicle.battery import Battery
from mock_vehicle.control import FlightControl
from mock_vehicle.estimator import Estimator
from mock_vehicle.faults import VehicleFaults
from mock_vehicle.flavour import ACCEPTED, Flavour
from mock_vehicle.geo import NedToGeodetic
from mock_vehicle.monitors import EkfMonitor, FenceMonitor, LinkMonitor
from mock_vehicle.params import ParamError, ParamStore
from mock_vehicle.physics import Body
from mock_vehicle.px4 import Px4Flavour
from mock_vehicle.services import GcsServices
from mock_vehicle.streams import StreamScheduler
from shiner_uav.core.geodesy import GeoPoint

ARDUPILOT = "ardupilot"
PX4 = "px4"
FLAVOURS = (ARDUPILOT, PX4)
REBOOT_SILENT_S = power.REBOOT_SILENT_S


@dataclass
class Event:
    """Something the autopilot did, for the --events log."""

    time_s: float
    sysid: int
    event: str
    data: dict[str, Any] = field(default_factory=dict)


class Autopilot:
    """One emulated vehicle (component 1 of system `sysid`)."""

    def __init__(
        self, sysid: int, flavour: str, body: Body, origin: GeoPoint, *,
        params: dict[str, float] | None = None, field: Callable[[float, float], float] | None = None,
        sensor_name: str = "LIGHT", sensor_rate_hz: float = 5.0, faults: VehicleFaults | None = None,
        start_s: float = 0.0, links: tuple[int, ...] = (0,), unix_time_offset_s: float | None = None,
    ) -> None:
        if flavour not in FLAVOURS:
            raise ValueError(f"autopilot flavour must be one of {FLAVOURS}, got {flavour!r}")
        if not 1 <= sysid <= 255:
            raise ValueError(f"sysid must be 1-255, got {sysid}")
        if len(sensor_name.encode()) > 10:
            raise ValueError(f"sensor name must be at most 10 characters, got {sensor_name!r}")
        self.sysid = sysid
        self.flavour: Flavour = Px4Flavour() if flavour == PX4 else ArduPilotFlavour()
        self.body = body
        self.origin = origin
        self.to_geodetic = NedToGeodetic(origin.lat_deg, origin.lon_deg, origin.alt_m)
        self.field = field
        self.sensor_name = sensor_name.encode()
        self.sensor_rate_hz = sensor_rate_hz
        self.faults = faults
        self.start_s = start_s
        self.links = tuple(links)
        self.unix_time_offset_s = unix_time_offset_s
        self.params = ParamStore(self.flavour.params, bytewise=self.flavour.bytewise)
        self.params.set(self.flavour.sysid_param, min(sysid, self.params.specs[self.flavour.sysid_param].high))
        for name, value in (params or {}).items():
            try:
                self.params.set(name, value)
            except ParamError as exc:
                raise ValueError(f"{flavour}: {exc}") from None
        self.outbox: list[tuple[int | None, Any]] = []
        self.events: list[Event] = []
        self.counters: dict[str, int] = {
            "messages_in": 0, "wrong_target": 0, "unknown_command": 0, "bad_setpoint": 0, "ignored_setpoint": 0,
            "unknown_param": 0, "refused_param": 0, "ignored_message": 0, "rejected_command": 0, "booting": 0,
        }
        self.battery = Battery()  # the pack survives a reboot
        self.services = GcsServices(self)  # stored mission, fence and rally points survive a reboot
        self.signing_key: bytes | None = None  # SETUP_SIGNING storage (GCS_Signing.cpp), survives a reboot
        self.signing_timestamp = 0
        self.signing_changed = False
        self.dead = False
        self.now_s = start_s
        self._reboot_until_s: float | None = None
        self._rebooted = False
        self._faults_active: dict[str, bool] = {}
        self._sensor_stuck: tuple[float, float | None] | None = None
        self._text_id = 0
        self._boot(start_s)

    def _boot(self, now_s: float) -> None:
        """Power-on state: disarmed in the boot mode, the timeline from zero, no home."""
        self.boot_s = now_s
        self.armed = False
        self.landed = True
        self.in_failsafe = False
        self.mode = self.flavour.initial_mode
        self.estimator = Estimator(self.flavour.timeline, self.p("MOCK_BOOT_SCALE"))
        self.control = FlightControl(self)
        self.battery_levels = self.flavour.new_battery_levels()
        self.fence_monitor = FenceMonitor()
        self.link_monitor = LinkMonitor()
        self.ekf_monitor = EkfMonitor()
        self.controller: tuple[int, int] | None = None
        defaults = dict(self.flavour.default_streams())
        if self.field is not None and self.sensor_rate_hz > 0:
            defaults[telemetry.NAMED_VALUE_FLOAT] = 1.0 / self.sensor_rate_hz  # the Lua script sends it unasked
        self.streams = StreamScheduler(defaults, self.links, now_s)
        self.flavour.boot(self)
        self.home_ned: tuple[float, float, float] | None = None
        self.ekf_origin_ned: tuple[float, float, float] | None = None
        self.est_ne: tuple[float, float] | None = None  # the filter's horizontal position (frozen without GPS)
        self.arm_time_s = now_s
        self.has_taken_off = False
        self.ground_since_s: float | None = now_s
        self.speed_override_mps: float | None = None
        self._last_tick_s: float | None = None
        self._next_heartbeat_s = now_s
        self._next_periodic_s = now_s
        self._next_slow_s = now_s
        self._slow_dt = 0.0
        self._geo_cache_t: float | None = None
        self._geo_cache = (0.0, 0.0, 0.0)
        self.apply_limits()

    # ------------------------------------------------------------------ helpers
    def p(self, name: str) -> float:
        """A parameter value."""
        return self.params.values[name]

    @property
    def mode_name(self) -> str:
        """Mode as the link layer names it (GUIDED, OFFBOARD, HOLD, LAND, ...)."""
        return self.flavour.mode_names.get(self.mode, f"UNKNOWN({self.mode})")

    @property
    def behaviour(self) -> str:
        """What the current mode does: guided, offboard, hold, brake, land, rtl, takeoff, hover."""
        return self.flavour.behaviour(self.mode)

    @property
    def t_boot_s(self) -> float:
        """Seconds since the autopilot (re)booted."""
        return self.now_s - self.boot_s

    def t_since_boot_s(self) -> float:
        """Seconds since boot at the last receive/tick."""
        return self.t_boot_s

    def t_faults_s(self) -> float:
        """Seconds since the mock started (the clock of the fault plan)."""
        return self.now_s - self.start_s

    def boot_ms(self) -> int:
        return int(max(0.0, self.t_boot_s) * 1000) & 0xFFFFFFFF

    def event(self, name: str, **data: Any) -> None:
        self.events.append(Event(self.now_s, self.sysid, name, data))

    def send(self, msg: Any, link_id: int | None = None) -> None:
        self.outbox.append((link_id, msg))

    def statustext(self, severity: int, text: str, link_id: int | None = None) -> None:
        """Queue a STATUSTEXT; longer than 50 bytes it goes in chunks with an id (MAVLink 2 chunking)."""
        raw = text.encode()[:200]
        if len(raw) <= 50:
            self.send(mavlink.MAVLink_statustext_message(severity, raw, 0, 0), link_id)
            return
        self._text_id = self._text_id % 65535 + 1
        for seq, i in enumerate(range(0, len(raw), 50)):
            self.send(mavlink.MAVLink_statustext_message(severity, raw[i:i + 50], self._text_id, seq), link_id)

    def apply_limits(self) -> None:
        """Physics limits and environment from the parameters."""
        self.body.set_limits(self.flavour.limits(self, self.speed_override_mps))
        self.body.set_environment((self.p("MOCK_WIND_N"), self.p("MOCK_WIND_E"), 0.0), self.p("MOCK_GUST"), self.p("MOCK_GPS_NOISE"))

    def set_param(self, name: str, value: float) -> float:
        """Set a parameter (ParamError if unknown or out of range) and apply its effect."""
        stored = self.params.set(name, value)
        if name == "MOCK_BOOT_SCALE":
            self.estimator.set_scale(stored)
        self.apply_limits()
        return stored

    def gps_lost(self) -> bool:
        return self.faults is not None and self.faults.gps_lost(self.t_faults_s())

    def position_ok(self) -> bool:
        """The EKF has a horizontal position estimate and an origin (Copter::position_ok)."""
        return self.estimator.origin_set and self.estimator.position_known

    def gps_ned(self) -> tuple[float, float, float]:
        """Position the GPS measures (truth + noise + glitch), NED m from the process origin."""
        n, e, d = self.body.position_ned_m
        en, ee, ed = self.body.gps_error_ned_m
        if self.faults is not None:
            gn, ge = self.faults.gps_offset_ne_m(self.t_faults_s())
            n, e = n + gn, e + ge
        return n + en, e + ee, d + ed

    def reported_ned(self) -> tuple[float, float, float]:
        """Position the EKF reports, NED m: the GPS while fused, else frozen horizontally (baro height)."""
        n, e, d = self.gps_ned()
        if self.est_ne is not None and not self.estimator.using_gps:
            return self.est_ne[0], self.est_ne[1], d
        return n, e, d

    def geodetic(self) -> tuple[float, float, float]:
        """Reported (lat_deg, lon_deg, alt_m), cached per physics step."""
        t = self.body.fleet.time_s
        if t != self._geo_cache_t:
            self._geo_cache = self.to_geodetic(*self.reported_ned())
            self._geo_cache_t = t
        return self._geo_cache

    def landed_state(self) -> int:
        """EXTENDED_SYS_STATE.landed_state."""
        return self.control.landed_state()

    # ------------------------------------------------------------------ input
    def receive(self, msg: Any, now_s: float, link_id: int = 0) -> None:
        """Handle one decoded MAVLink message from link `link_id` at time now_s (s)."""
        if self.dead:
            return
        self.now_s = now_s
        if self._reboot_until_s is not None or not self.estimator.answering:
            self.counters["booting"] += 1  # nothing listens while the autopilot boots
            return
        inbox.handle(self, msg, link_id)

    # -- mode, arming, take-off (also called by failsafes) --
    def set_mode(self, custom_mode: int, src: tuple[int, int] | None = None, reason: str = "command") -> int:
        """Switch mode; returns a MAV_RESULT."""
        result = self.flavour.mode_allowed(self, custom_mode)
        if result != ACCEPTED:
            return result
        if src is not None:
            self.controller = src
        if custom_mode == self.mode and self.behaviour in ("guided", "offboard"):
            return ACCEPTED
        self.enter_mode(custom_mode, reason)
        return ACCEPTED

    def enter_mode(self, mode: int, reason: str) -> None:
        """Switch to mode without checks (failsafes, completions)."""
        old = self.mode_name
        self.mode = mode
        self.control.enter(self.behaviour)
        self.flavour.mode_entered(self)
        self.event("mode_change", mode=self.mode_name, previous=old, reason=reason)

    def arm(self, force: bool = False, src: tuple[int, int] | None = None) -> int:
        """Arm (pre-arm checks; forced arming still runs the mandatory ones); returns a MAV_RESULT."""
        if self.armed:
            return ACCEPTED
        reasons = self.flavour.arm_failures(self, forced=force)
        if reasons:
            return self.flavour.refuse_arm(self, reasons)
        self.armed = True
        if src is not None:
            self.controller = src
        self.arm_time_s = self.ground_since_s = self.now_s
        self.has_taken_off = False
        if self.estimator.origin_set and self.landed:
            self._set_home(self.reported_ned())  # home is reset to where the vehicle arms
        self.body.set_motors(True)
        self.flavour.on_armed(self, force)
        self.event("arm", forced=force)
        return ACCEPTED

    def disarm(self, force: bool = False, reason: str = "command") -> int:
        """Disarm (refused in the air unless forced); returns a MAV_RESULT."""
        if not self.armed:
            return ACCEPTED
        if not self.landed and not force:
            self.statustext(2, self.flavour.disarm_refused_text())
            return self.flavour.disarm_refused_result
        self.armed = False
        self.control.takeoff_down = None
        self.control.sp_kind = "none"
        self.body.set_motors(False)
        self.body.command((0.0, 0.0, 0.0))
        self.flavour.on_disarmed(self, reason)
        self.event("disarm", reason=reason)
        return ACCEPTED

    def _set_home(self, ned: tuple[float, float, float]) -> None:
        """AP_AHRS::set_home: store it and send HOME_POSITION on every link (GCS_SEND_MESSAGE(MSG_HOME))."""
        self.home_ned = ned
        self.send(telemetry.home_position(self))

    def took_off(self, alt_m: float | None) -> None:
        """The vehicle left the ground (take-off command or a climbing offboard setpoint)."""
        self.landed = False
        self.has_taken_off = True
        self.ground_since_s = None
        self.control.landed_since_s = None
        self.event("takeoff", alt_m=None if alt_m is None else round(alt_m, 2))

    # ------------------------------------------------------------------ tick
    def tick(self, now_s: float) -> list[tuple[int | None, Any]]:
        """Advance to now_s (s). Returns and clears the outbox."""
        self.now_s = now_s
        if self.dead or (self.faults is not None or self._reboot_until_s is not None) and self._reboot_pending(now_s):
            self.body.fleet.advance_to(now_s)
            self.outbox.clear()
            return []
        self.body.fleet.advance_to(now_s)
        dt = 0.0 if self._last_tick_s is None else max(0.0, now_s - self._last_tick_s)
        self._last_tick_s = now_s
        faults = self.faults
        est = self.estimator
        if faults is None:
            est.update(now_s - self.boot_s, False, False)
        else:
            t_f = now_s - self.start_s
            est.update(now_s - self.boot_s, faults.gps_lost(t_f), faults.gps_offset_ne_m(t_f) != (0.0, 0.0))
            power.fault_events(self, t_f)
        if not est.answering:
            self.outbox.clear()
            return []
        if est.texts:
            for text in est.take_texts():
                self.statustext(6, text)
        if est.events:
            for ev in est.take_events():
                self._estimator_event(ev)
        self.control.update_landing()
        self.control.update(dt)
        self._slow_dt += dt
        if now_s >= self._next_slow_s:  # battery, monitors and failsafes at 10 Hz, as the autopilots' slow loops
            self._next_slow_s = now_s + 0.1
            self._slow(self._slow_dt)
            self._slow_dt = 0.0
        telemetry.emit(self)
        out, self.outbox = self.outbox, []
        return out

    def _slow(self, dt: float) -> None:
        flavour = self.flavour
        flavour.battery_drain(self, dt)
        if self.armed:
            flavour.battery(self)
            self._fence()
            flavour.link_loss(self)
            flavour.auto_disarm(self)
        est = self.estimator
        transition = self.ekf_monitor.check(self.now_s, self.armed, est.origin_set, est.position_known,
                                            flavour.ekf_check_enabled(self))
        if transition is not None:
            flavour.ekf_failsafe(self, transition)
        if self.now_s >= self._next_periodic_s:
            self._next_periodic_s = self.now_s + 1.0
            flavour.periodic(self)

    def _reboot_pending(self, now_s: float) -> bool:
        return power.reboot_pending(self, now_s)

    def request_reboot(self, reason: str = "command") -> None:
        """Reboot: silent for REBOOT_SILENT_S with the motors off (in the air it falls), then boot."""
        power.request_reboot(self, reason)

    def _estimator_event(self, ev: str) -> None:
        if ev in ("origin_set", "gps_lost"):  # the filter's position freezes here until it fuses the GPS again
            n, e, d = self.gps_ned()
            self.est_ne = (n, e)
            if ev == "origin_set":
                self.ekf_origin_ned = (n, e, d)
                if self.home_ned is None:
                    self._set_home((n, e, d))
        self.event(f"ekf_{ev}")

    def _fence(self) -> None:
        if self.landed or self.home_ned is None:
            return
        n, e, d = self.body.position_ned_m
        home = self.home_ned
        self.flavour.fence(self, math.hypot(n - home[0], e - home[1]), home[2] - d)

    def sensor_value(self) -> float | None:
        """The sensor reading at the true position now (None without a field)."""
        if self.field is None:
            return None
        n, e, _ = self.body.position_ned_m
        return float(self.field(n, e))
