"""What MavsdkLink hears: MAVSDK Telemetry subscriptions and MavlinkDirect messages into the state.

Telemetry gives position, velocity_ned, gps_info, battery, landed_state and heading; MavlinkDirect
gives every message as JSON, from which HEARTBEAT (mode, armed, flavour), the health reports
(telemetry.apply_health) and the sensor are decoded exactly as the pymavlink backend decodes them.
MAVSDK calls back on its own threads; each callback is handed to the loop (_threadsafe) first.
"""

from __future__ import annotations

import json
import math
from typing import Any, Callable

from shiner_uav.link import modes
from shiner_uav.link.base import AUTOPILOT_COMPONENT, OWN_COMPONENT, LinkAttributes
from shiner_uav.link.telemetry import apply_health, is_reading

_HEALTH_MESSAGES = frozenset({"GPS_RAW_INT", "SYS_STATUS", "EKF_STATUS_REPORT", "ESTIMATOR_STATUS", "STATUSTEXT",
                              "SYSTEM_TIME"})


class _Unsub:
    """Binds a plugin's unsubscribe_<name> so close() can release every subscription alike."""

    def __init__(self, plugin: Any, method: str) -> None:
        self._fn = getattr(plugin, method)

    def unsubscribe(self, handle: Any) -> None:
        self._fn(handle)


class MavsdkTelemetry(LinkAttributes):
    """_subscribe and the callbacks (on the loop thread); _waiters gets the events "heartbeat",
    "position" and "sensor". Besides LinkAttributes the link provides the discovered _system and
    _threadsafe, and keeps the _plugins, the _handles and _heading_deg (degrees) set here."""

    _system: Any
    _plugins: dict[str, Any]
    _handles: list[tuple[Any, Any]]
    _heading_deg: float
    _threadsafe: Callable[..., None]

    def _subscribe(self) -> None:
        """Create the plugins for the discovered system and subscribe to what fills the state."""
        from mavsdk.plugins.action import Action
        from mavsdk.plugins.mavlink_direct import MavlinkDirect
        from mavsdk.plugins.offboard import Offboard
        from mavsdk.plugins.telemetry import Telemetry

        raw_system = self._system._system
        tel = Telemetry(raw_system)
        direct = MavlinkDirect(raw_system)
        self._plugins = {"telemetry": tel, "direct": direct, "offboard": Offboard(raw_system),
                         "action": Action(raw_system)}
        ts = self._threadsafe
        subs: list[tuple[Any, str, Callable[..., None]]] = [
            (tel, "position", lambda d, _u: ts(self._on_position, d)),
            (tel, "velocity_ned", lambda d, _u: ts(self._on_velocity, d)),
            (tel, "gps_info", lambda d, _u: ts(self._on_gps, d)),
            (tel, "battery", lambda d, _u: ts(self._on_battery, d)),
            (tel, "landed_state", lambda d, _u: ts(self._on_landed, d)),
            (tel, "heading", lambda d, _u: ts(self._on_heading, d)),
        ]
        for plugin, name, callback in subs:
            handle = getattr(plugin, f"subscribe_{name}")(callback)
            self._handles.append((_Unsub(plugin, f"unsubscribe_{name}"), handle))
        handle = direct.subscribe_message("", lambda m, _u: ts(self._on_direct, m))
        self._handles.append((_Unsub(direct, "unsubscribe_message"), handle))

    def _on_position(self, p: Any) -> None:
        now = self.clock.now()
        f = self._fields
        f.update(position_time_s=now, alt_amsl_m=p.absolute_altitude_m, relative_alt_m=p.relative_altitude_m)
        if self.position_filter.offer(p.latitude_deg, p.longitude_deg, f["vn_mps"], f["ve_mps"], now):
            f.update(lat_deg=p.latitude_deg, lon_deg=p.longitude_deg)
        else:  # a jump no copter flies: keep the last plausible position (plausibility.py)
            self.counters["implausible_positions"] += 1
        f.update(position_jump_since_s=self.position_filter.since_s, position_jump_m=self.position_filter.jump_m)
        if math.isfinite(p.absolute_altitude_m) and math.isfinite(p.relative_altitude_m):
            self.home_amsl_m = p.absolute_altitude_m - p.relative_altitude_m
        self.last_seen["GLOBAL_POSITION_INT"] = now
        self._waiters.offer("position")

    def _on_velocity(self, v: Any) -> None:
        self._fields.update(vn_mps=v.north_m_s, ve_mps=v.east_m_s, vd_mps=v.down_m_s)

    def _on_gps(self, g: Any) -> None:
        self._fields["gps_fix_type"] = int(g.fix_type)
        self.last_seen["GPS_RAW_INT"] = self.clock.now()

    def _on_battery(self, b: Any) -> None:
        f = self._fields
        if math.isfinite(b.remaining_percent):
            f["battery_remaining_pct"] = float(b.remaining_percent)
        if math.isfinite(b.voltage_v) and b.voltage_v > 0:
            f["battery_voltage_v"] = float(b.voltage_v)

    def _on_landed(self, state: Any) -> None:
        # LandedState: UNKNOWN 0, ON_GROUND 1, IN_AIR 2, TAKING_OFF 3, LANDING 4
        self._fields["in_air"] = None if int(state) == 0 else int(state) != 1

    def _on_heading(self, h: Any) -> None:
        if math.isfinite(h.heading_deg):
            self._heading_deg = float(h.heading_deg)

    def _on_direct(self, m: Any) -> None:
        """One MavlinkDirect message: HEARTBEAT, health reports and the sensor from (sysid, 1)."""
        if m.system_id != self.sysid:
            return
        self.counters["messages"] += 1
        name = m.message_name
        if m.component_id != AUTOPILOT_COMPONENT and not (name == "NAMED_VALUE_FLOAT"
                                                          and m.component_id != OWN_COMPONENT):
            self.counters["other_component"] += 1
            return
        now = self.clock.now()
        self.last_seen[name] = now
        if name == "HEARTBEAT":
            fields = self._json(m.fields_json)
            flavour = modes.autopilot_flavour(int(fields.get("autopilot", -1)))
            if flavour is None:
                self.counters["other_component"] += 1
                return
        if m.component_id == AUTOPILOT_COMPONENT:
            self._fields["autopilot_heard_s"] = now  # the link is alive: any message counts, not only HEARTBEAT
        if name == "HEARTBEAT":
            f = self._fields
            f["heartbeat_time_s"] = now
            f["autopilot"] = flavour
            f["mode"] = modes.mode_name(flavour, int(fields.get("custom_mode", 0)))
            f["armed"] = bool(int(fields.get("base_mode", 0)) & 128)
            self._waiters.offer("heartbeat")
        elif name in _HEALTH_MESSAGES:
            fields = self._json(m.fields_json)
            apply_health(self._fields, name, fields.get, now, self.flavour, self._chunks)
        if self.sensor.kind == "named_value" and name == "NAMED_VALUE_FLOAT":
            fields = self._json(m.fields_json)
            if str(fields.get("name", "")).rstrip("\x00") == self.sensor.name:
                self._sensor(fields.get("value"), now)
        elif name == self._sensor_msg:
            self._sensor(self._json(m.fields_json).get(self.sensor.field), now)

    def _json(self, text: str) -> dict[str, Any]:
        try:
            fields = json.loads(text)
        except ValueError:  # libmav writes NaN as nan, which is not JSON
            self.counters["bad_values"] += 1
            return {}
        return fields if isinstance(fields, dict) else {}

    def _sensor(self, value: Any, now: float) -> None:
        if is_reading(value):
            self._fields.update(sensor_value=float(value), sensor_time_s=now)
            self._waiters.offer("sensor")
        else:  # NaN/inf or a non-numeric field: not a reading (the sensor goes stale instead)
            self.counters["bad_values"] += 1
