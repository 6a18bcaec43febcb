"""Preflight checks of what the vehicle, its sensor and the swarm bus showed (pure: Facts in, Check out)."""

from __future__ import annotations

import math

from shiner_uav.agent.hard_limits import ceiling_problem, distance_text, layer_warning, position_problem
from shiner_uav.agent.health import (
    EKF_ATTITUDE,
    EKF_CONST_POS_MODE,
    EKF_POS_HORIZ_ABS,
    EKF_POS_HORIZ_REL,
    EKF_POS_VERT_ABS,
    EKF_VELOCITY_HORIZ,
    EKF_VELOCITY_VERT,
)
from shiner_uav.ground.checklist import FAIL, PASS, WARN, Check, Facts

RATE_OK = 0.7
"""A stream arriving at less than this share of the requested rate is short."""
NEEDED_STREAMS = ("GLOBAL_POSITION_INT", "GPS_RAW_INT", "SYS_STATUS", "SYSTEM_TIME", "EKF_STATUS_REPORT",
                  "ESTIMATOR_STATUS")
"""What the agent's health judgement and clock depend on; a short one is a FAIL (others a WARN)."""
HDOP_GOOD, HDOP_POOR = 2.0, 5.0
EKF_NEEDED = {EKF_ATTITUDE: "attitude", EKF_VELOCITY_HORIZ: "horizontal velocity", EKF_VELOCITY_VERT: "vertical velocity",
              EKF_POS_HORIZ_REL: "relative horizontal position", EKF_POS_HORIZ_ABS: "absolute horizontal position",
              EKF_POS_VERT_ABS: "vertical position"}
OWN_AGENT_RADIUS_M = 15.0
"""A status of this sysid heard within this of the vehicle is its own agent, already running."""


def _no_vehicle(name: str, f: Facts) -> Check | None:
    return None if f.heartbeat else Check(name, FAIL, "no vehicle to check (no HEARTBEAT)")


def heartbeat(f: Facts) -> Check:
    if f.heartbeat:
        flavour = {"ardupilot": "ArduPilot", "px4": "PX4"}.get(f.flavour or "", str(f.flavour))
        return Check("heartbeat", PASS, f"HEARTBEAT from sysid {f.sysid}: {flavour}, mode {f.mode}")
    others = sorted(f.other_autopilots)
    extra = f"; heard an autopilot with sysid {', '.join(map(str, others))} instead" if others else ""
    return Check("heartbeat", FAIL, f"no HEARTBEAT from sysid {f.sysid} on {f.connect}"
                 + (f" ({f.connect_error})" if f.connect_error else "") + extra)


def armed(f: Facts) -> Check:
    if (c := _no_vehicle("armed", f)) is not None:
        return c
    if f.armed:
        return Check("armed", FAIL, "the vehicle is armed: disarm it (the agent takes off from disarmed, on the ground)")
    return Check("armed", PASS, f"disarmed, in {f.mode}")


def streams(f: Facts) -> Check:
    """The streams the agent asks for arrive at the rates it asks for."""
    if (c := _no_vehicle("streams", f)) is not None:
        return c
    if f.stream_error:
        return Check("streams", FAIL, f.stream_error)
    short = {n: (r, m) for n, (r, m) in f.streams.items() if m < RATE_OK * r}
    text = ", ".join(f"{n} {m:.1f}/{r:g} Hz" for n, (r, m) in sorted(short.items()))
    if any(n in NEEDED_STREAMS for n in short):
        return Check("streams", FAIL, f"short of the requested rate: {text}")
    if short:
        return Check("streams", WARN, f"short of the requested rate: {text}")
    fast = sorted(n for n, (r, m) in f.streams.items() if m > 2.0 * r + 1.0)
    summary = ", ".join(f"{n} {m:.1f} Hz" for n, (r, m) in sorted(f.streams.items()) if n == "GLOBAL_POSITION_INT")
    if fast:
        return Check("streams", WARN, f"{len(f.streams)} streams at their rates ({summary}); faster than asked: "
                     f"{', '.join(fast)} (another ground station asked for more: CPU and radio load)")
    return Check("streams", PASS, f"{len(f.streams)} streams at the requested rates ({summary})")


def sensor(f: Facts) -> Check:
    """The sensor value arrives, is a number, and changes."""
    s = f.sensor
    if s is None:
        return Check("sensor", FAIL, "no sensor configured")
    if not s.values and not s.bad:
        return Check("sensor", FAIL, f"no {s.source} in {s.window_s:.0f} s")
    if not s.values:
        return Check("sensor", FAIL, f"{s.source}: {s.bad} readings, none a number (NaN / inf)")
    rate = len(s.values) / max(s.window_s, 1e-9)
    lo, hi = min(s.values), max(s.values)
    brightness = ""
    if f.cfg is not None:
        from shiner_uav.agent.controller import BrightnessMap

        b = BrightnessMap(f.cfg.sensor)
        brightness = f" (brightness {b(lo):.3g}..{b(hi):.3g})"
    if s.bad:
        return Check("sensor", WARN, f"{s.source}: {s.bad} of {s.bad + len(s.values)} readings not a number")
    if rate < 1.0:
        return Check("sensor", WARN, f"{s.source}: {len(s.values)} readings at {rate:.1f} Hz (slower than the 1 Hz steps)")
    if hi == lo:
        return Check("sensor", WARN, f"{s.source}: constant {lo:g} over {len(s.values)} readings: stuck, or a steady "
                     "light; change what it senses to see it move")
    return Check("sensor", PASS, f"{s.source}: {len(s.values)} readings at {rate:.1f} Hz, {lo:.4g}..{hi:.4g}{brightness}")


def gps(f: Facts) -> Check:
    if (c := _no_vehicle("gps", f)) is not None:
        return c
    need = f.cfg.health.min_satellites
    sats = "?" if f.satellites is None else str(f.satellites)
    hdop = "?" if f.hdop is None else f"{f.hdop:.2f}"
    what = f"fix type {f.gps_fix}, {sats} satellites, HDOP {hdop}"
    if f.gps_fix < 3:
        return Check("gps", FAIL, f"{what}: no 3D fix" + (f" after waiting {f.waited_s:.0f} s" if f.waited_s else ""))
    if f.satellites is not None and f.satellites < need:
        return Check("gps", FAIL, f"{what}: fewer than health.min_satellites = {need}")
    if f.hdop is None:
        return Check("gps", WARN, f"{what}: HDOP not reported")
    if f.hdop > HDOP_POOR:
        return Check("gps", FAIL, f"{what}: HDOP above {HDOP_POOR:g} (metres of error, with vehicles "
                     f"{f.cfg.rule.spacing_m:g} m apart)")
    if f.hdop > HDOP_GOOD:
        return Check("gps", WARN, f"{what}: HDOP above {HDOP_GOOD:g}")
    return Check("gps", PASS, what)


def ekf(f: Facts) -> Check:
    if (c := _no_vehicle("ekf", f)) is not None:
        return c
    name = "ESTIMATOR_STATUS" if f.flavour == "px4" else "EKF_STATUS_REPORT"
    if f.ekf_flags is None:
        return Check("ekf", FAIL, f"no {name}")
    flags = f.ekf_flags
    missing = [label for bit, label in EKF_NEEDED.items() if not flags & bit]
    if missing:
        return Check("ekf", FAIL, f"{name} flags 0x{flags:04x}: no {', '.join(missing)}")
    if flags & EKF_CONST_POS_MODE:
        return Check("ekf", FAIL, f"{name} flags 0x{flags:04x}: constant position mode (not using GPS)")
    return Check("ekf", PASS, f"{name} flags 0x{flags:04x}: attitude, velocity, absolute position")


def prearm(f: Facts) -> Check:
    if (c := _no_vehicle("prearm", f)) is not None:
        return c
    if f.prearm_ok is None:
        return Check("prearm", WARN, "the autopilot does not report its pre-arm state (SYS_STATUS)")
    if not f.prearm_ok:
        return Check("prearm", FAIL, "pre-arm checks failing" + (f": {f.arming_text}" if f.arming_text else ""))
    return Check("prearm", PASS, "pre-arm checks pass (SYS_STATUS)")


def _position_known(f: Facts) -> bool:
    return all(map(math.isfinite, (f.lat_deg, f.lon_deg, f.alt_amsl_m))) and not (
        abs(f.lat_deg) < 1e-7 and abs(f.lon_deg) < 1e-7)


def reference(f: Facts) -> Check:
    """Distance from the reference point (and inside the agent's fence), as the agent will check it."""
    if (c := _no_vehicle("reference", f)) is not None:
        return c
    if f.reference is None:
        return Check("reference", WARN, "no reference point ([reference] or --reference): the operator's go must "
                     "bring one; the agent checks the distance then")
    if not _position_known(f):
        return Check("reference", FAIL, "no position from the autopilot to measure the distance from")
    from shiner_uav.link.base import VehicleState

    v = VehicleState(lat_deg=f.lat_deg, lon_deg=f.lon_deg, alt_amsl_m=f.alt_amsl_m, relative_alt_m=f.relative_alt_m)
    problem = position_problem(v, f.reference, f.cfg)
    if problem is not None:
        return Check("reference", FAIL, problem)
    from shiner_uav.agent.controller import own_ned_m

    n, e, _ = own_ned_m(f.lat_deg, f.lon_deg, f.alt_amsl_m, f.reference)
    return Check("reference", PASS, f"{distance_text(math.hypot(n, e))} from the reference point "
                 f"(hard_limits.max_distance_m = {f.cfg.hard_limits.max_distance_m:g} m), inside the fence")


def ceiling(f: Facts) -> Check:
    problem = ceiling_problem(f.cfg, f.sysid)
    if problem is not None:
        return Check("ceiling", FAIL, problem)
    warning = layer_warning(f.cfg)
    alt = f.cfg.layer.altitude_m(f.sysid)
    if warning is not None:
        return Check("ceiling", WARN, f"layer {alt:g} m under the ceiling, but {warning}")
    return Check("ceiling", PASS, f"layer {alt:g} m above home, under hard_limits.ceiling_m = "
                 f"{f.cfg.hard_limits.ceiling_m:g} m")


def clock(f: Facts) -> Check:
    """The companion's clock against the autopilot's GPS time (SYSTEM_TIME.time_unix_usec).

    Decided: beyond the tolerance is a FAIL although the agent flies on GPS time: a companion
    seconds off has no working time sync and drifts further in the day; its signing stamps, logs
    and flight records carry its own clock, and a clock that ends up more than a minute behind
    the autopilot's makes every signed MAVLink packet too old for ArduPilot (mavlink_helpers.h
    signature check, timestamps raised to GPS time in GCS_Signing.cpp). Fixed on the bench."""
    if (c := _no_vehicle("clock", f)) is not None:
        return c
    if f.clock_offset_s is None:
        return Check("clock", WARN, "no GPS time from the autopilot (SYSTEM_TIME.time_unix_usec = 0 or not sent): "
                     "not checked")
    off, tol = f.clock_offset_s, f.clock_tolerance_s
    text = f"the companion's clock is {off:+.2f} s off the autopilot's GPS time"
    if abs(off) > tol:
        return Check("clock", FAIL, f"{text} (tolerance {tol:g} s): set its time (chrony with the GPS, or NTP)")
    return Check("clock", PASS, f"{text} (tolerance {tol:g} s)")


def bus_security(f: Facts) -> Check:
    b = f.bus
    if b is None:
        return Check("bus_security", WARN, "not checked: give --keyring DIR (or --insecure) to check the swarm bus")
    if b.keyring_problem:
        return Check("bus_security", FAIL, b.keyring_problem)
    if not b.secure:
        return Check("bus_security", WARN, b.description)
    if b.keyring_warning:
        return Check("bus_security", WARN, f"{b.description}; but {b.keyring_warning}")
    return Check("bus_security", PASS, b.description)


def neighbours(f: Facts) -> Check:
    b = f.bus
    if b is None:
        return Check("neighbours", WARN, "not checked (no swarm bus)")
    if not b.others:
        rejected = f"; {b.rejected} payloads refused (unsigned, unknown or forged)" if b.rejected else ""
        return Check("neighbours", WARN, f"no other vehicle heard on shiner/{b.swarm}/** in {b.window_s:.0f} s: alone "
                     f"on the bus, or the network or Zenoh profile does not reach them{rejected}")
    heard = ", ".join(f"{s} ({how})" for s, how in sorted(b.others.items()))
    return Check("neighbours", PASS, f"heard sysids {heard}")


def duplicate_sysid(f: Facts) -> Check:
    """Nobody else on the bus uses this sysid (a status at this vehicle's position is its own agent)."""
    b = f.bus
    if b is None:
        return Check("duplicate_sysid", WARN, "not checked (no swarm bus)")
    if not b.own_heard:
        return Check("duplicate_sysid", PASS, f"no other vehicle on the bus uses sysid {f.sysid}")
    from shiner_uav.core.geodesy import GeoPoint, geodetic_to_ned

    away = []
    for lat, lon in b.own_heard:
        if lat is None or lon is None or not _position_known(f):
            away.append(None)
            continue
        n, e, _ = geodetic_to_ned(lat, lon, f.alt_amsl_m, GeoPoint(lat_deg=f.lat_deg, lon_deg=f.lon_deg,
                                                                     alt_m=f.alt_amsl_m))
        d = math.hypot(n, e)
        if d > OWN_AGENT_RADIUS_M:
            away.append(d)
    if not away:
        return Check("duplicate_sysid", PASS, f"sysid {f.sysid} heard only at this vehicle's position: its own agent "
                     "is running")
    where = "position unknown" if any(d is None for d in away) else \
        f"{distance_text(min(d for d in away if d is not None))} from this vehicle"
    return Check("duplicate_sysid", FAIL, f"another vehicle on the bus uses sysid {f.sysid} ({where}): every "
                 "vehicle needs its own sysid (SYSID_THISMAV) and keys")


def mavlink_signing(f: Facts) -> Check:
    s = f.signing
    if not s.source:
        hint = " (the keyring holds one: set [link] signing_key or --signing-key)" if s.keyring_has_key else \
            " (shiner-uav keys mavlink, then [link] signing_key)"
        return Check("mavlink_signing", WARN, "MAVLink unsigned: anyone who reaches the telemetry link can command "
                     f"the vehicle{hint}")
    if not f.heartbeat:
        return Check("mavlink_signing", FAIL, f"signing key from {s.source}, but no vehicle answered")
    if s.signed == 0:
        return Check("mavlink_signing", FAIL, f"signing key from {s.source}, but the autopilot's packets are unsigned (or "
                     "signed with another key): provision it with shiner-uav keys mavlink")
    if s.unsigned:
        return Check("mavlink_signing", WARN, f"signed with {s.source}; {s.unsigned} of {s.signed + s.unsigned} packets "
                     "from the autopilot unsigned")
    return Check("mavlink_signing", PASS, f"signed both ways with the key from {s.source} ({s.signed} packets)")
