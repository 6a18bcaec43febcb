"""What PymavlinkLink hears: bytes from the transport -> MAVLink messages -> the vehicle state.

Everything runs on the event loop thread: the transport hands bytes to ``_on_data`` as they
arrive, pymavlink's codec decodes them (about 20 us a message), and the state, the counters and
any waiting command are updated at once. Only (sysid, 1) fills the state (a NAMED_VALUE_FLOAT
sensor may come from another component of the vehicle); every other sender is counted.
"""

from __future__ import annotations

from typing import Any, Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from shiner_uav.link import modes
from shiner_uav.link.base import AUTOPILOT_COMPONENT, OWN_COMPONENT, LinkResources, VehicleState
from shiner_uav.link.telemetry import apply_health, is_reading

_LANDED_IN_AIR = {
    mavlink2.MAV_LANDED_STATE_ON_GROUND: False,
    mavlink2.MAV_LANDED_STATE_IN_AIR: True,
    mavlink2.MAV_LANDED_STATE_TAKEOFF: True,
    mavlink2.MAV_LANDED_STATE_LANDING: True,
}


class PymavlinkDecoder(LinkResources):
    """_on_data (the transport's callback) and _handle; _waiters gets every message from the vehicle.
    Besides LinkAttributes the link provides: mav (the codec), taps, _custom_mode and _snapshot
    (the cached VehicleState, None once a field changed)."""

    mav: Any
    taps: list[Callable[[Any], None]]
    _custom_mode: int | None
    _snapshot: VehicleState | None

    def _on_data(self, data: bytes, datagram: bool) -> None:
        mav = self.mav
        if datagram and mav.buf_len() > 0:
            # a datagram holds whole packets: a tail left by the last one was garbage
            self.counters["bad_packets"] += 1
            mav.buf = bytearray()
            mav.buf_index = 0
            mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
        try:
            msgs = mav.parse_buffer(data)
        except Exception:  # robust parsing should never raise; a codec bug must not kill the link
            self.counters["bad_packets"] += 1
            mav.buf = bytearray()
            mav.buf_index = 0
            return
        if msgs:
            from_vehicle = False
            for msg in msgs:
                from_vehicle |= self._handle(msg)
            if from_vehicle and self._transport is not None:
                self._transport.adopt_peer()

    def _handle(self, msg: Any) -> bool:
        """Decode one message into the state; True if it came from the vehicle (sysid, 1)."""
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self.counters["bad_packets"] += 1
            return False
        self.counters["messages"] += 1
        if self._tlog is not None:
            self._tlog_write(msg.get_msgbuf())
        for tap in self.taps:
            tap(msg)
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        if src_sys != self.sysid:
            self.counters["wrong_sysid"] += 1
            return False
        if src_comp != AUTOPILOT_COMPONENT:
            if not (mtype == "NAMED_VALUE_FLOAT" and src_comp != OWN_COMPONENT):
                self.counters["other_component"] += 1
                return False
        now = self.clock.now()
        self.last_seen[mtype] = now
        f = self._fields
        self._snapshot = None  # every message from the vehicle updates some field
        if mtype == "HEARTBEAT":
            flavour = modes.autopilot_flavour(msg.autopilot)
            if flavour is None:  # a GCS or companion reusing the vehicle's sysid and component
                self.counters["other_component"] += 1
                return False
        if src_comp == AUTOPILOT_COMPONENT:
            f["autopilot_heard_s"] = now  # the link is alive: any message counts, not only HEARTBEAT
        if mtype == "HEARTBEAT":
            f["heartbeat_time_s"] = now
            f["autopilot"] = flavour
            self._custom_mode = msg.custom_mode
            f["mode"] = modes.mode_name(flavour, msg.custom_mode)
            f["armed"] = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
        elif mtype == "GLOBAL_POSITION_INT":
            f["position_time_s"] = now
            lat, lon, vn, ve = msg.lat * 1e-7, msg.lon * 1e-7, msg.vx * 0.01, msg.vy * 0.01
            if self.position_filter.offer(lat, lon, vn, ve, now):
                f["lat_deg"], f["lon_deg"] = lat, lon
            else:  # a jump no copter flies: keep the last plausible position (plausibility.py)
                self.counters["implausible_positions"] += 1
            f["position_jump_since_s"] = self.position_filter.since_s
            f["position_jump_m"] = self.position_filter.jump_m
            f["alt_amsl_m"] = msg.alt * 1e-3
            f["relative_alt_m"] = msg.relative_alt * 1e-3
            f["vn_mps"] = vn
            f["ve_mps"] = ve
            f["vd_mps"] = msg.vz * 0.01
            self.home_amsl_m = (msg.alt - msg.relative_alt) * 1e-3
        elif mtype == "SYS_STATUS":
            apply_health(f, mtype, lambda name: getattr(msg, name, None), now, self.flavour)
            if msg.battery_remaining >= 0:
                f["battery_remaining_pct"] = float(msg.battery_remaining)
            if msg.voltage_battery != 0xFFFF:
                f["battery_voltage_v"] = msg.voltage_battery * 1e-3
        elif mtype == "BATTERY_STATUS":
            if msg.id == 0:
                if msg.battery_remaining >= 0:
                    f["battery_remaining_pct"] = float(msg.battery_remaining)
                cells = [v for v in msg.voltages if v != 0xFFFF]
                if cells and "SYS_STATUS" not in self.last_seen:
                    f["battery_voltage_v"] = sum(cells) * 1e-3
        elif mtype == "EXTENDED_SYS_STATE":
            f["in_air"] = _LANDED_IN_AIR.get(msg.landed_state)
        elif mtype == "HOME_POSITION":
            self.home_amsl_m = msg.altitude * 1e-3
        else:
            apply_health(f, mtype, lambda name: getattr(msg, name, None), now, self.flavour, self._chunks)
        if self.sensor.kind == "named_value":
            if mtype == "NAMED_VALUE_FLOAT" and msg.name == self.sensor.name:
                self._sensor(msg.value, now)
        elif mtype == self._sensor_msg:
            self._sensor(getattr(msg, self.sensor.field, None), now)
        if mtype == "COMMAND_ACK" and not self._ack_for_us(msg):
            self.counters["ack_not_for_us"] += 1
        elif self._waiters:
            self._waiters.offer(msg)
        return src_comp == AUTOPILOT_COMPONENT

    def _sensor(self, value: Any, now: float) -> None:
        if is_reading(value):
            self._fields["sensor_value"] = float(value)
            self._fields["sensor_time_s"] = now
            self._snapshot = None
        else:  # NaN/inf or a non-numeric field: not a reading (the sensor goes stale instead)
            self.counters["bad_values"] += 1

    def _ack_for_us(self, msg: Any) -> bool:
        # old firmware leaves the target fields 0 (MAVLink 1 ACKs have none)
        return msg.target_system in (0, self.sysid) and msg.target_component in (0, OWN_COMPONENT)
