"""Preflight checks of the autopilot's parameters (pure: Facts in, Check out).

Parameter meanings: ArduCopter 4.5 (ArduCopter/Parameters.cpp GUID_TIMEOUT, SYSID_THISMAV;
libraries/AC_Fence/AC_Fence.cpp FENCE_*; libraries/AP_BattMonitor/AP_BattMonitor_Params.cpp
BATT_*), PX4 (src/modules/commander/commander_params.yaml COM_OF_LOSS_T, COM_OBL_RC_ACT,
COM_LOW_BAT_ACT; geofence GF_*; mavlink MAV_SYS_ID).
"""

from __future__ import annotations

from shiner_uav.agent.config import BARO_DRIFT_M
from shiner_uav.ground.checklist import FAIL, PASS, WARN, Check, Facts

ARDUPILOT_PARAMS = ("SYSID_THISMAV", "GUID_TIMEOUT", "FENCE_ENABLE", "FENCE_TYPE", "FENCE_ALT_MAX", "FENCE_ACTION",
                    "BATT_MONITOR", "BATT_FS_LOW_ACT", "BATT_FS_CRT_ACT", "BATT_LOW_VOLT", "BATT_LOW_MAH",
                    "BATT_CRT_VOLT", "BATT_CRT_MAH")
PX4_PARAMS = ("MAV_SYS_ID", "COM_OF_LOSS_T", "COM_OBL_RC_ACT", "GF_ACTION", "GF_MAX_VER_DIST", "COM_LOW_BAT_ACT",
              "BAT_LOW_THR", "BAT_CRIT_THR")

TIMEOUT_RANGE_S = (1.0, 3.0)
"""The autopilot's own setpoint timeout: long enough for a loaded companion resending at 10 Hz,
short enough that a vehicle whose companion died does not fly its last velocity for long."""
FENCE_ALT_MARGIN_M = 2 * BARO_DRIFT_M
"""The autopilot's altitude fence must clear the highest layer by two barometers' drift."""

BATT_ACTIONS = {0: "none", 1: "Land", 2: "RTL", 3: "SmartRTL or RTL", 4: "SmartRTL or Land", 5: "Terminate",
                6: "DO_LAND_START or RTL", 7: "Brake or Land"}
OBL_ACTIONS = {0: "Position mode", 1: "Altitude mode", 2: "Stabilized", 3: "Return", 4: "Land", 5: "Hold",
               6: "Terminate", 7: "Disarm"}
PX4_BAT_ACTIONS = {0: "warning only", 1: "Return", 2: "Land", 3: "Return at critical, land at emergency"}
FENCE_ACTIONS = {0: "report only", 1: "RTL or Land", 2: "Land", 3: "SmartRTL or RTL or Land", 4: "Brake or Land",
                 5: "SmartRTL or Land"}
GF_ACTIONS = {0: "none", 1: "warning", 2: "Hold", 3: "Return", 4: "Terminate", 5: "Land"}


def params_for(flavour: str | None) -> tuple[str, ...]:
    """The parameters the checks read from an autopilot of this flavour."""
    return PX4_PARAMS if flavour == "px4" else ARDUPILOT_PARAMS


def _p(f: Facts, name: str) -> float | None:
    return f.params.get(name)


def _no_vehicle(name: str, f: Facts) -> Check | None:
    if not f.heartbeat:
        return Check(name, FAIL, "no vehicle to check (no HEARTBEAT)")
    return None


def _unread(name: str, *params: str) -> Check:
    return Check(name, WARN, f"could not read {', '.join(params)} (no PARAM_VALUE): not checked")


def sysid(f: Facts) -> Check:
    """SYSID_THISMAV / MAV_SYS_ID equals --sysid."""
    param = "MAV_SYS_ID" if f.flavour == "px4" else "SYSID_THISMAV"
    if not f.heartbeat:
        others = sorted(f.other_autopilots)
        if others:
            return Check("sysid", FAIL, f"the autopilot on this link is sysid {', '.join(map(str, others))}, not "
                         f"{f.sysid}: set {param} = {f.sysid} or start with --sysid {others[0]}")
        return Check("sysid", FAIL, "no vehicle to check (no HEARTBEAT)")
    value = _p(f, param)
    if value is None:
        return Check("sysid", WARN, f"HEARTBEAT from sysid {f.sysid}, but {param} could not be read")
    if int(value) != f.sysid:
        return Check("sysid", FAIL, f"{param} = {int(value)}, not {f.sysid}")
    return Check("sysid", PASS, f"{param} = {f.sysid}")


def setpoint_timeout(f: Facts) -> Check:
    """GUID_TIMEOUT (ArduPilot) or COM_OF_LOSS_T and COM_OBL_RC_ACT (PX4)."""
    if (c := _no_vehicle("setpoint_timeout", f)) is not None:
        return c
    lo, hi = TIMEOUT_RANGE_S
    param = "COM_OF_LOSS_T" if f.flavour == "px4" else "GUID_TIMEOUT"
    value = _p(f, param)
    if value is None:
        return _unread("setpoint_timeout", param)
    what = (f"{param} = {value:g} s" + ("" if f.flavour == "px4" else ": velocity targets are held this long "
                                          "after the last setpoint"))
    if value > hi:
        return Check("setpoint_timeout", FAIL, f"{param} = {value:g} s: a vehicle whose companion stops keeps flying "
                     f"its last velocity for {value:g} s; set {lo:g}-{hi:g} s")
    verdict, detail = PASS, what
    if value < lo:
        verdict, detail = WARN, (f"{param} = {value:g} s: shorter than {lo:g} s, a stalled companion (CPU, Zenoh) "
                                 f"makes the vehicle brake; {lo:g}-{hi:g} s recommended")
    if f.flavour == "px4":
        act = _p(f, "COM_OBL_RC_ACT")
        if act is None:
            return _unread("setpoint_timeout", "COM_OBL_RC_ACT")
        name = OBL_ACTIONS.get(int(act), f"unknown ({int(act)})")
        if int(act) in (6, 7):
            return Check("setpoint_timeout", FAIL, f"COM_OBL_RC_ACT = {int(act)} ({name}): an offboard loss would drop "
                         "the vehicle out of the sky; use 5 (Hold), 4 (Land) or 3 (Return)")
        if int(act) in (1, 2):
            verdict = WARN if verdict == PASS else verdict
            detail += f"; COM_OBL_RC_ACT = {int(act)} ({name}) needs a pilot on the sticks"
        else:
            detail += f", then {name} (COM_OBL_RC_ACT = {int(act)})"
    return Check("setpoint_timeout", verdict, detail)


def fence(f: Facts) -> Check:
    """The autopilot's own fence: enabled, and its altitude above the highest layer.

    Decided: disabled is a WARN, not a FAIL. ArduPilot ships with FENCE_ENABLE = 0 (and PX4 with
    GF_ACTION = 2 but GF_MAX_VER_DIST = 0, no altitude limit), the agent enforces its own fence
    and ceiling before and during flight, and the checklist must pass on an autopilot's defaults;
    but the autopilot's fence is the line that still holds when the companion misbehaves, so every
    real vehicle should have it, and an enabled fence *below* the layers is a FAIL: the autopilot
    would end the flight of every vehicle that reaches its layer."""
    if (c := _no_vehicle("fence", f)) is not None:
        return c
    highest = f.cfg.layer.highest_m()
    need = highest + FENCE_ALT_MARGIN_M
    ceiling = f.cfg.hard_limits.ceiling_m
    if f.flavour == "px4":
        action, vert = _p(f, "GF_ACTION"), _p(f, "GF_MAX_VER_DIST")
        if action is None or vert is None:
            return _unread("fence", "GF_ACTION", "GF_MAX_VER_DIST")
        name = GF_ACTIONS.get(int(action), str(int(action)))
        if vert > 0 and vert < need:
            return Check("fence", FAIL, f"GF_MAX_VER_DIST = {vert:g} m is below the highest layer ({highest:g} m) + "
                         f"{FENCE_ALT_MARGIN_M:g} m: the geofence ({name}) would end the flight at the layer")
        if int(action) in (0, 1) or vert <= 0:
            why = f"GF_ACTION = {int(action)} ({name})" if int(action) in (0, 1) else "GF_MAX_VER_DIST = 0 (no limit)"
            return Check("fence", WARN, f"autopilot geofence not enforcing an altitude ({why}): only the agent's fence "
                         f"and ceiling limit the flight; set GF_MAX_VER_DIST to {need:g}-{ceiling:g} m")
        return Check("fence", PASS, f"geofence {name} at {vert:g} m (highest layer {highest:g} m)")
    enable, ftype, alt_max = _p(f, "FENCE_ENABLE"), _p(f, "FENCE_TYPE"), _p(f, "FENCE_ALT_MAX")
    if enable is None or ftype is None or alt_max is None:
        return _unread("fence", "FENCE_ENABLE", "FENCE_TYPE", "FENCE_ALT_MAX")
    low_alt = bool(int(ftype) & 1) and alt_max < need
    if low_alt and enable:
        return Check("fence", FAIL, f"FENCE_ALT_MAX = {alt_max:g} m is below the highest layer ({highest:g} m) + "
                     f"{FENCE_ALT_MARGIN_M:g} m: the fence would end the flight at the layer")
    if not enable:
        later = (f"; and raise FENCE_ALT_MAX ({alt_max:g} m) above {need:g} m before enabling it" if low_alt else "")
        return Check("fence", WARN, "autopilot fence disabled (FENCE_ENABLE = 0, ArduPilot's default): only the "
                     "agent's fence and ceiling limit the flight; set FENCE_ENABLE = 1 with FENCE_TYPE altitude + "
                     f"circle{later}")
    action = _p(f, "FENCE_ACTION")
    act = "?" if action is None else FENCE_ACTIONS.get(int(action), str(int(action)))
    if not int(ftype) & 1:
        return Check("fence", WARN, f"fence enabled (FENCE_TYPE = {int(ftype)}) without an altitude limit: add 1 "
                     f"(max altitude) with FENCE_ALT_MAX {need:g}-{ceiling:g} m")
    if action is not None and int(action) == 0:
        return Check("fence", WARN, "fence enabled but FENCE_ACTION = 0 (report only): it stops nothing")
    detail = f"fence enabled: {act} above FENCE_ALT_MAX = {alt_max:g} m (highest layer {highest:g} m)"
    if alt_max > ceiling:
        return Check("fence", WARN, detail + f", above the ceiling hard_limits.ceiling_m = {ceiling:g} m")
    return Check("fence", PASS, detail)


def battery_failsafe(f: Facts) -> Check:
    """A battery monitor and the autopilot's own low / critical battery actions."""
    if (c := _no_vehicle("battery_failsafe", f)) is not None:
        return c
    if f.flavour == "px4":
        act = _p(f, "COM_LOW_BAT_ACT")
        if act is None:
            return _unread("battery_failsafe", "COM_LOW_BAT_ACT")
        name = PX4_BAT_ACTIONS.get(int(act), str(int(act)))
        if int(act) == 0:
            return Check("battery_failsafe", WARN, "COM_LOW_BAT_ACT = 0 (warning only): only the agent lands on a low "
                         "battery; a vehicle whose companion stopped flies on to empty")
        return Check("battery_failsafe", PASS, f"COM_LOW_BAT_ACT = {int(act)} ({name}), low at "
                     f"{100 * (_p(f, 'BAT_LOW_THR') or 0):.0f} %, critical at {100 * (_p(f, 'BAT_CRIT_THR') or 0):.0f} %")
    monitor = _p(f, "BATT_MONITOR")
    low, crit = _p(f, "BATT_FS_LOW_ACT"), _p(f, "BATT_FS_CRT_ACT")
    if monitor is None or low is None or crit is None:
        return _unread("battery_failsafe", "BATT_MONITOR", "BATT_FS_LOW_ACT", "BATT_FS_CRT_ACT")
    if int(monitor) == 0:
        return Check("battery_failsafe", FAIL, "BATT_MONITOR = 0: no battery monitor, so neither the autopilot nor the "
                     f"agent (battery_low_pct = {f.cfg.failsafe.battery_low_pct:g} %) can land on a low battery")
    names = f"low: {BATT_ACTIONS.get(int(low), int(low))}, critical: {BATT_ACTIONS.get(int(crit), int(crit))}"
    if 5 in (int(low), int(crit)):
        return Check("battery_failsafe", WARN, f"{names}: Terminate stops the motors in the air")
    if int(low) == 0 and int(crit) == 0:
        return Check("battery_failsafe", WARN, "BATT_FS_LOW_ACT = BATT_FS_CRT_ACT = 0 (ArduPilot's default): only the "
                     f"agent lands at {f.cfg.failsafe.battery_low_pct:g} %; a vehicle whose companion stopped flies on "
                     "to empty; set BATT_FS_LOW_ACT = 2 (RTL) and BATT_FS_CRT_ACT = 1 (Land)")
    thresholds = [(_p(f, "BATT_LOW_VOLT") or 0.0) > 0 or (_p(f, "BATT_LOW_MAH") or 0.0) > 0,
                  (_p(f, "BATT_CRT_VOLT") or 0.0) > 0 or (_p(f, "BATT_CRT_MAH") or 0.0) > 0]
    if (int(low) and not thresholds[0]) or (int(crit) and not thresholds[1]):
        return Check("battery_failsafe", WARN, f"{names}, but its threshold (BATT_LOW_VOLT / BATT_CRT_VOLT or _MAH) "
                     "is 0: the action never triggers")
    return Check("battery_failsafe", PASS, names)
