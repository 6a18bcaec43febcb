"""Gathering the preflight facts: the autopilot over MAVLink, the sensor, the swarm bus (the I/O edge).

Sequence: listen on the bus from the start (if one is given), connect, wait for a HEARTBEAT
from (sysid, 1), ask for the streams the agent asks for (its own rates), read the parameters,
wait up to `wait_s` for the vehicle to report a position (a cold boot takes ~40 s), then
measure for `measure_s`: each stream's rate, every sensor reading, SYSTEM_TIME against the
companion's clock (`unix_time`, shifted by the hidden --fault-clock-offset-s in tests), whether
the autopilot's packets are signed. Nothing is sent that changes the vehicle: no mode, no arm,
no parameter set.
"""

from __future__ import annotations

import asyncio
import math
import time
from typing import Any, Callable

from shiner_uav.agent.clocks import ClockOffset
from shiner_uav.agent.health import ground_missing
from shiner_uav.ground.checklist import BusFacts, Facts, SensorFacts, SigningFacts
from shiner_uav.ground.checks_autopilot import params_for
from shiner_uav.link.base import LinkError, SensorSpec
from shiner_uav.link.probe import MessageLog, read_params
from shiner_uav.link.telemetry import streams_for

HEARTBEAT_TIMEOUT_S = 10.0


def sensor_spec(cfg: Any) -> SensorSpec:
    s = cfg.sensor
    if s.source == "named_value":
        return SensorSpec(kind="named_value", name=s.name)
    if s.source == "message":
        return SensorSpec(kind="message", message=s.message, field=s.field)
    return SensorSpec()


def _sensor_source(cfg: Any) -> str:
    s = cfg.sensor
    return {"named_value": f"NAMED_VALUE_FLOAT {s.name!r}", "message": f"{s.message}.{s.field}",
            "file": f"file {s.path}", "command": f"command {' '.join(s.command)}"}[s.source]


class _Readings:
    """Sensor readings from the link (taps) and the last GPS_RAW_INT's HDOP."""

    def __init__(self, link: Any, cfg: Any) -> None:
        self.cfg = cfg.sensor
        self.values: list[float] = []
        self.bad = 0
        self.hdop: float | None = None
        self.on = False
        link.taps.append(self._on)

    def _on(self, msg: Any) -> None:
        mtype = msg.get_type()
        if mtype == "GPS_RAW_INT":
            self.hdop = None if msg.eph in (0xFFFF, None) else msg.eph / 100.0
        if not self.on:
            return
        value = None
        if self.cfg.source == "named_value" and mtype == "NAMED_VALUE_FLOAT":
            name = msg.name.decode(errors="replace") if isinstance(msg.name, bytes) else str(msg.name)
            if name.split("\x00", 1)[0] == self.cfg.name:
                value = msg.value
        elif self.cfg.source == "message" and mtype == self.cfg.message.upper():
            value = getattr(msg, self.cfg.field, None)
        if value is None:
            return
        if isinstance(value, (int, float)) and math.isfinite(value):
            self.values.append(float(value))
        else:
            self.bad += 1


async def gather(sysid: int, connect: str, cfg: Any, *, reference: Any = None, signing_key: bytes | None = None,
                 signing_source: str = "", keyring_has_mavlink_key: bool = False, bus: BusFacts | None = None,
                 station: Any = None, wait_s: float = 60.0, measure_s: float = 5.0,
                 unix_time: Callable[[], float] = time.time, clock_tolerance_s: float = 1.0) -> Facts:
    """Every fact the checks need (see the module docstring)."""
    from shiner_uav.clock import MonotonicClock
    from shiner_uav.link.pymavlink_link import PymavlinkLink

    clock = MonotonicClock()
    facts = Facts(sysid, connect, cfg, reference=reference, clock_tolerance_s=clock_tolerance_s, bus=bus,
                  signing=SigningFacts(source=signing_source, keyring_has_key=keyring_has_mavlink_key))
    t0 = time.monotonic()
    link = PymavlinkLink(connect, sysid, clock, sensor_spec(cfg), signing_key=signing_key,
                         allow_unsigned=signing_key is not None)
    log = MessageLog(link)
    readings = _Readings(link, cfg)
    try:
        await link.open()
        try:
            await link.wait_heartbeat(min(HEARTBEAT_TIMEOUT_S, wait_s))
        except LinkError as exc:
            facts.connect_error = str(exc).split(" on ")[0] if " within " in str(exc) else str(exc)
            facts.other_autopilots = dict(log.other_autopilots)
            return _finish(facts, station, bus, t0)
        facts.heartbeat = True
        facts.flavour = link.state().autopilot
        rates = (cfg.telemetry.stream_rate_hz, cfg.telemetry.status_rate_hz)
        try:
            await link.request_streams(*rates)
        except LinkError as exc:
            facts.stream_error = str(exc)
        facts.params = await read_params(link, list(params_for(facts.flavour)))
        end = time.monotonic() + wait_s
        while time.monotonic() < end and ground_missing(_with_sensor(link.state()), clock.now(), cfg):
            await asyncio.sleep(0.2)
        facts.waited_s = time.monotonic() - t0
        await _measure(facts, link, log, readings, cfg, measure_s, unix_time, clock)
        _vehicle(facts, link.state(), readings)
        requested = {st.name: (rates[0] if st.fast else rates[1]) for st in streams_for(facts.flavour)}
        facts.streams = {name: (hz, log.rate_hz(name)) for name, hz in requested.items()}
        facts.signing.signed, facts.signing.unsigned = log.signed, log.unsigned
    finally:
        log.stop()
        await link.close()
    return _finish(facts, station, bus, t0)


def _with_sensor(state: Any) -> Any:
    """Health without the sensor (judged on its own): a sensor value that is never stale."""
    import dataclasses

    return dataclasses.replace(state, sensor_value=0.0, sensor_time_s=math.inf)


async def _measure(facts: Facts, link: Any, log: MessageLog, readings: _Readings, cfg: Any, measure_s: float,
                   unix_time: Callable[[], float], clock: Any) -> None:
    local = None
    if cfg.sensor.source in ("file", "command"):
        from shiner_uav.agent.sensor import LocalSensor

        local = LocalSensor(cfg.sensor, clock)
    offset = ClockOffset()
    log.restart()
    readings.on = True
    sensor = SensorFacts(_sensor_source(cfg))
    end = time.monotonic() + measure_s
    while time.monotonic() < end:
        st = link.state()
        offset.offer_report(st.system_time_unix_s, st.system_time_rx_s, unix_time(), clock.now())
        if local is not None:
            if await local.read_once() is None:
                sensor.bad += 1
            else:
                sensor.values.append(float(local.value))  # type: ignore[arg-type]
        await asyncio.sleep(0.2)
    readings.on = False
    sensor.window_s = measure_s
    if local is None:
        sensor.values, sensor.bad = list(readings.values), readings.bad
    facts.sensor = sensor
    facts.clock_offset_s = None if offset.offset_s is None else -offset.offset_s


def _vehicle(facts: Facts, st: Any, readings: _Readings) -> None:
    facts.mode, facts.armed = st.mode, st.armed
    facts.gps_fix, facts.satellites, facts.hdop = st.gps_fix_type, st.gps_satellites, readings.hdop
    facts.ekf_flags, facts.prearm_ok = st.ekf_flags, st.prearm_ok
    facts.arming_text = st.arming_text
    facts.lat_deg, facts.lon_deg, facts.alt_amsl_m = st.lat_deg, st.lon_deg, st.alt_amsl_m
    facts.relative_alt_m = st.relative_alt_m


def _finish(facts: Facts, station: Any, bus: BusFacts | None, t0: float) -> Facts:
    """What the bus showed over the whole run: other sysids, this sysid elsewhere, refusals."""
    if station is None or bus is None:
        return facts
    bus.window_s = time.monotonic() - t0
    seen: dict[int, set[str]] = {}
    for sysid in range(1, 256):
        if station.states.latest(sysid) is not None:
            seen.setdefault(sysid, set()).add("state")
    for sysid in station.statuses:
        seen.setdefault(sysid, set()).add("status")
    bus.others = {s: ", ".join(sorted(k)) for s, k in seen.items() if s != facts.sysid}
    own_status = station.statuses.get(facts.sysid)
    if own_status is not None:
        bus.own_heard.append((own_status[0].lat_deg, own_status[0].lon_deg))
    elif facts.sysid in seen:
        bus.own_heard.append((None, None))  # states only: no position to compare
    bus.rejected = int(getattr(station.bus, "counters", {}).get("rejected", 0))
    return facts
