"""Is the vehicle fit to fly? Judged from what the autopilot reports, never from a message arriving.

Pure functions of a VehicleState and the time. A real ArduPilot sends GLOBAL_POSITION_INT with
lat = lon = 0 long before it has a position and keeps sending frozen values when GPS is lost
(shared/notes/autopilot-protocol.md, "Real ArduCopter 4.5.5, from a cold boot"), so a position
counts only when
- GLOBAL_POSITION_INT is fresh and not at (0, 0),
- GPS_RAW_INT says a 3D fix (fix_type >= 3), fresh,
- the estimator (EKF_STATUS_REPORT on ArduPilot, ESTIMATOR_STATUS on PX4, same bits; ArduPilot
  AP_NavEKF3 send_status_report, PX4 mavlink ESTIMATOR_STATUS stream) has an absolute horizontal
  position (0x10) and is not in constant position mode (0x80), fresh, once it has reported at all,
  and flags no GPS glitch (ArduPilot 0x8000, PX4 0x400),
- the reports have not jumped farther than the vehicle can fly (shiner_uav/link/plausibility.py: the
  link then keeps the last plausible position and says since when the reports are implausible).
Before take-off also: enough satellites, SYS_STATUS's MAV_SYS_STATUS_PREARM_CHECK healthy (when
the autopilot reports that bit), a fresh sensor value and a known autopilot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from shiner_uav.agent.config import AgentConfig
from shiner_uav.link.base import VehicleState
from shiner_uav.link.modes import PX4

EKF_ATTITUDE = 0x0001
EKF_VELOCITY_HORIZ = 0x0002
EKF_VELOCITY_VERT = 0x0004
EKF_POS_HORIZ_REL = 0x0008
EKF_POS_HORIZ_ABS = 0x0010
EKF_POS_VERT_ABS = 0x0020
EKF_CONST_POS_MODE = 0x0080
EKF_PRED_POS_HORIZ_ABS = 0x0200
ARDUPILOT_EKF_UNINITIALIZED = 0x0400  # EKF_STATUS_REPORT only (ESTIMATOR_STATUS uses 0x400 for a GPS glitch)
ARDUPILOT_EKF_GPS_GLITCHING = 0x8000  # EKF_STATUS_REPORT EKF_GPS_GLITCHING (ardupilotmega.xml)
PX4_GPS_GLITCH = 0x0400  # ESTIMATOR_STATUS ESTIMATOR_GPS_GLITCH (common.xml)

POSITION_STALE = "position_stale"
GPS_LOST = "gps_lost"
GPS_GLITCH = "gps_glitch"


@dataclass(frozen=True)
class PositionJudgement:
    """ok, or the failsafe kind ("position_stale" | "gps_lost") and a short reason."""

    ok: bool
    kind: str = ""
    detail: str = ""


def heartbeat_fresh(v: VehicleState, now_s: float, cfg: AgentConfig) -> bool:
    """The autopilot is heard: it sent a HEARTBEAT once, and some message (of any kind) within
    timeouts.heartbeat_lost_s. Under heavy packet loss three HEARTBEATs in a row go missing
    (2.7% a second at 30% loss) while ten other messages a second still arrive: the link is alive."""
    hb = v.heartbeat_time_s
    if hb is None:
        return False
    last = hb if v.autopilot_heard_s is None else max(hb, v.autopilot_heard_s)
    return now_s - last <= cfg.timeouts.heartbeat_lost_s


def sensor_fresh(v: VehicleState, now_s: float, cfg: AgentConfig) -> bool:
    s = v.sensor_time_s
    return (s is not None and v.sensor_value is not None and math.isfinite(v.sensor_value)
            and now_s - s <= cfg.timeouts.sensor_stale_s)


def _age(t: float | None, now_s: float) -> float:
    return math.inf if t is None else now_s - t


def position_problems(v: VehicleState, now_s: float, cfg: AgentConfig) -> list[tuple[str, str]]:
    """Every reason the position is not a real, current estimate: (kind, label), worst first.

    Kinds: "gps_lost" (no 3D fix), "gps_glitch" (the EKF flags a glitch, or the reports jumped),
    "position_stale" (no report, lat = lon = 0, an EKF without an absolute position)."""
    out: list[tuple[str, str]] = []
    stale_s = cfg.health.status_stale_s
    age = _age(v.position_time_s, now_s)
    if v.position_time_s is None:
        out.append((POSITION_STALE, "position (no GLOBAL_POSITION_INT yet)"))
    elif age > cfg.timeouts.position_stale_s:
        out.append((POSITION_STALE, f"position (no GLOBAL_POSITION_INT for {age:.1f} s)"))
    elif not all(map(math.isfinite, (v.lat_deg, v.lon_deg, v.alt_amsl_m))):
        out.append((POSITION_STALE, "position (not a number)"))
    elif abs(v.lat_deg) < 1e-7 and abs(v.lon_deg) < 1e-7:
        out.append((POSITION_STALE, "position (lat = lon = 0: the EKF has no origin yet)"))
    if v.position_jump_since_s is not None:
        jump = f" {v.position_jump_m:.0f} m" if v.position_jump_m is not None else ""
        out.append((GPS_GLITCH, f"plausible position (the reports jumped{jump}, more than the vehicle can fly)"))
    gps_age = _age(v.gps_time_s, now_s)
    if v.gps_fix_type < 3:
        out.append((GPS_LOST, f"GPS 3D fix (fix type {v.gps_fix_type})"))
    elif v.gps_time_s is not None and gps_age > stale_s:
        out.append((GPS_LOST, f"GPS report (no GPS_RAW_INT for {gps_age:.1f} s)"))
    if v.ekf_flags is not None:
        ekf_age = _age(v.ekf_time_s, now_s)
        flags = v.ekf_flags
        name = "ESTIMATOR_STATUS" if v.autopilot == PX4 else "EKF_STATUS_REPORT"
        if ekf_age > stale_s:
            out.append((POSITION_STALE, f"EKF report (no {name} for {ekf_age:.1f} s)"))
        elif v.autopilot != PX4 and flags & ARDUPILOT_EKF_UNINITIALIZED:
            out.append((POSITION_STALE, f"EKF position (flags 0x{flags:04x}: not initialised)"))
        elif not flags & EKF_POS_HORIZ_ABS:
            out.append((POSITION_STALE, f"EKF position (flags 0x{flags:04x}: no absolute horizontal position)"))
        elif flags & EKF_CONST_POS_MODE:
            out.append((POSITION_STALE, f"EKF position (flags 0x{flags:04x}: constant position mode)"))
        if flags & (PX4_GPS_GLITCH if v.autopilot == PX4 else ARDUPILOT_EKF_GPS_GLITCHING):
            out.append((GPS_GLITCH, f"EKF position (flags 0x{flags:04x}: GPS glitch)"))
    return out


def judge_position(v: VehicleState, now_s: float, cfg: AgentConfig) -> PositionJudgement:
    """The in-flight judgement: a GPS loss is "gps_lost", any other bad estimate "position_stale"."""
    problems = position_problems(v, now_s, cfg)
    if not problems:
        return PositionJudgement(True)
    gps = [p for p in problems if p[0] == GPS_LOST]
    kind, detail = gps[0] if gps else problems[0]
    return PositionJudgement(False, kind, detail)


def ground_missing(v: VehicleState, now_s: float, cfg: AgentConfig) -> list[str]:
    """What a take-off still waits for, in the order a vehicle gets them; [] when fit to fly."""
    missing: list[str] = []
    if not heartbeat_fresh(v, now_s, cfg):
        missing.append("heartbeat")
    if v.autopilot is None:
        missing.append("known autopilot")
    missing += [label for _, label in position_problems(v, now_s, cfg)]
    sats = v.gps_satellites
    if v.gps_fix_type >= 3 and sats is not None and sats < cfg.health.min_satellites:
        missing.append(f"GPS satellites ({sats} < {cfg.health.min_satellites})")
    if v.prearm_ok is False:
        missing.append("pre-arm checks")
    elif v.prearm_ok and _age(v.sys_status_time_s, now_s) > cfg.health.status_stale_s:
        missing.append("pre-arm checks (no SYS_STATUS)")
    if not sensor_fresh(v, now_s, cfg):
        missing.append("sensor value")
    return missing


def autopilot_says(v: VehicleState, now_s: float, max_age_s: float = 120.0) -> str:
    """The autopilot's latest reason about arming ("PreArm: ..."), else its latest STATUSTEXT; "" if none recent."""
    if v.arming_text and _age(v.arming_text_time_s, now_s) <= max_age_s:
        return v.arming_text
    if v.statustext and _age(v.statustext_time_s, now_s) <= max_age_s:
        return v.statustext
    return ""


def airborne(v: VehicleState) -> bool:
    """Armed and off the ground (in the air, or more than 0.5 m above home)."""
    return bool(v.armed and (v.in_air is True or (math.isfinite(v.relative_alt_m) and v.relative_alt_m > 0.5)))


def climbing(v: VehicleState) -> bool:
    """Airborne and above 0.5 m after a take-off command: the take-off was accepted."""
    return bool(v.armed and v.in_air and math.isfinite(v.relative_alt_m) and v.relative_alt_m > 0.5)
