"""Flight-mode numbers of both autopilot flavours, and readable MAVLink names.

Mode names are normalised across flavours: "GUIDED" (ArduPilot) / "OFFBOARD" (PX4) is the
companion-controlled mode; "LOITER" and "HOLD" are synonyms when setting a mode (ArduPilot
reports LOITER, PX4 AUTO.LOITER reports HOLD); unknown numbers read "UNKNOWN(<custom_mode>)".
"""

from __future__ import annotations

ARDUPILOT = "ardupilot"
PX4 = "px4"

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12

# ArduCopter/mode.h Mode::Number
ARDUCOPTER_MODES: dict[int, str] = {
    0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL",
    7: "CIRCLE", 9: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP", 15: "AUTOTUNE", 16: "POSHOLD",
    17: "BRAKE", 18: "THROW", 19: "AVOID_ADSB", 20: "GUIDED_NOGPS", 21: "SMART_RTL",
    22: "FLOWHOLD", 23: "FOLLOW", 24: "ZIGZAG", 25: "SYSTEMID", 26: "AUTOROTATE", 27: "AUTO_RTL",
    28: "TURTLE",
}
ARDUCOPTER_NUMBERS: dict[str, int] = {name: num for num, name in ARDUCOPTER_MODES.items()}
ARDUCOPTER_NUMBERS["HOLD"] = ARDUCOPTER_NUMBERS["LOITER"]

# PX4 px4_custom_mode.h: custom_mode = main << 16 | sub << 24
PX4_MAIN_MANUAL, PX4_MAIN_ALTCTL, PX4_MAIN_POSCTL, PX4_MAIN_AUTO = 1, 2, 3, 4
PX4_MAIN_ACRO, PX4_MAIN_OFFBOARD, PX4_MAIN_STABILIZED, PX4_MAIN_RATTITUDE = 5, 6, 7, 8
PX4_MAIN_MODES: dict[int, str] = {
    1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZE", 8: "RATTITUDE",
}
PX4_AUTO_SUB_MODES: dict[int, str] = {
    1: "AUTO_READY", 2: "TAKEOFF", 3: "HOLD", 4: "MISSION", 5: "RTL", 6: "LAND", 7: "RTGS",
    8: "FOLLOW", 9: "PRECLAND",
}
# name -> (main, sub) for DO_SET_MODE [1, main, sub]
PX4_NUMBERS: dict[str, tuple[int, int]] = {name: (main, 0) for main, name in PX4_MAIN_MODES.items()}
PX4_NUMBERS.update({name: (PX4_MAIN_AUTO, sub) for sub, name in PX4_AUTO_SUB_MODES.items()})
PX4_NUMBERS["LOITER"] = PX4_NUMBERS["HOLD"]
PX4_NUMBERS["BRAKE"] = PX4_NUMBERS["HOLD"]  # PX4 has no BRAKE: hold position is the nearest


def autopilot_flavour(heartbeat_autopilot: int) -> str | None:
    """HEARTBEAT.autopilot -> "ardupilot" | "px4" | None (anything else)."""
    if heartbeat_autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
        return ARDUPILOT
    if heartbeat_autopilot == MAV_AUTOPILOT_PX4:
        return PX4
    return None


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4 HEARTBEAT.custom_mode for a main/sub mode pair."""
    return (main << 16) | (sub << 24)


def mode_name(flavour: str | None, custom_mode: int) -> str:
    """Normalised mode name of a HEARTBEAT.custom_mode, or "UNKNOWN(<custom_mode>)"."""
    custom_mode = int(custom_mode)
    if flavour == ARDUPILOT:
        name = ARDUCOPTER_MODES.get(custom_mode)
    elif flavour == PX4:
        main = (custom_mode >> 16) & 0xFF
        sub = (custom_mode >> 24) & 0xFF
        name = PX4_AUTO_SUB_MODES.get(sub) if main == PX4_MAIN_AUTO else PX4_MAIN_MODES.get(main)
    else:
        name = None
    return name if name is not None else f"UNKNOWN({custom_mode})"


def normalise_mode(mode: str) -> str:
    """Upper-case a requested mode name; "POSITION" etc. stay as given."""
    return mode.strip().upper().replace(" ", "_")


def modes_match(flavour: str | None, wanted: str, reported: str) -> bool:
    """Whether a reported mode name satisfies a requested one (LOITER == HOLD; PX4 BRAKE == HOLD)."""
    wanted, reported = normalise_mode(wanted), normalise_mode(reported)
    if wanted == reported:
        return True
    hold = {"LOITER", "HOLD"} | ({"BRAKE"} if flavour == PX4 else set())
    return wanted in hold and reported in hold


def control_mode(flavour: str | None) -> str:
    """The companion-controlled mode of a flavour: GUIDED (ArduPilot) or OFFBOARD (PX4)."""
    return "OFFBOARD" if flavour == PX4 else "GUIDED"


def do_set_mode_params(flavour: str | None, mode: str) -> tuple[float, float, float]:
    """MAV_CMD_DO_SET_MODE param1..3 for a mode name; ValueError naming the mode if unknown."""
    mode = normalise_mode(mode)
    if flavour == PX4:
        if mode == "GUIDED":
            mode = "OFFBOARD"
        if mode not in PX4_NUMBERS:
            raise ValueError(f"unknown PX4 mode {mode!r} (known: {', '.join(sorted(PX4_NUMBERS))})")
        main, sub = PX4_NUMBERS[mode]
        return 1.0, float(main), float(sub)
    if flavour == ARDUPILOT:
        if mode == "OFFBOARD":
            mode = "GUIDED"
        if mode not in ARDUCOPTER_NUMBERS:
            raise ValueError(f"unknown ArduPilot Copter mode {mode!r} (known: {', '.join(sorted(ARDUCOPTER_NUMBERS))})")
        return 1.0, float(ARDUCOPTER_NUMBERS[mode]), 0.0
    raise ValueError(f"cannot set mode {mode!r}: autopilot flavour unknown (no HEARTBEAT from a known autopilot yet)")


def _enum_name(enum: str, value: int, prefix: str) -> str:
    try:
        from pymavlink.dialects.v20 import common

        entry = common.enums[enum].get(int(value))
        if entry is not None and entry.name:
            return entry.name.removeprefix(prefix)
    except Exception:  # names are cosmetic: never let them break an error message
        pass
    return str(int(value))


def command_name(command: int) -> str:
    """MAV_CMD number -> "NAV_TAKEOFF" style name (the number if unknown)."""
    return _enum_name("MAV_CMD", command, "MAV_CMD_")


def result_name(result: int) -> str:
    """MAV_RESULT number -> "DENIED" style name; -1 means no answer (timeout)."""
    if int(result) == -1:
        return "NO_ACK"
    return _enum_name("MAV_RESULT", result, "MAV_RESULT_")
