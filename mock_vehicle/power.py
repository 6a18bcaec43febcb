"""The vehicle's power life and fault windows: death, reboot, and the fault events of the log.

A death (`die_at_s`) silences the vehicle for good with its motors off; a reboot
(`reboot_at_s`, or MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN while disarmed) silences it for
REBOOT_SILENT_S with its motors off (in the air it falls), then it boots again: disarmed,
in its boot mode, the boot timeline from zero, no EKF origin and no home.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from mock_vehicle.autopilot import Autopilot

REBOOT_SILENT_S = 3.0  # reset and bootloader before the boot timeline starts again


def reboot_pending(ap: Autopilot, now_s: float) -> bool:
    """Reboot fault: silent, motors off, then the boot timeline from zero. True while silent."""
    if ap._reboot_until_s is not None:
        if now_s < ap._reboot_until_s:
            return True
        ap._reboot_until_s = None
        ap._boot(now_s)
        ap.event("boot")
        return False
    faults = ap.faults
    if faults is None:
        return False
    t = ap.t_faults_s()
    if faults.die_at_s is not None and t >= faults.die_at_s:
        ap.dead = True
        ap.armed = False
        ap.body.set_motors(False)
        ap.event("died")
        return True
    if faults.reboot_at_s is not None and not ap._rebooted and t >= faults.reboot_at_s:
        ap._rebooted = True
        request_reboot(ap, "fault")
        return True
    return False


def request_reboot(ap: Autopilot, reason: str = "command") -> None:
    """Reboot: silent for REBOOT_SILENT_S with the motors off (in the air it falls), then boot."""
    ap._reboot_until_s = ap.now_s + REBOOT_SILENT_S
    ap.armed = False
    ap.body.set_motors(False)
    ap.body.command((0.0, 0.0, 0.0))
    ap.event("reboot", silent_s=REBOOT_SILENT_S, reason=reason)


def fault_events(ap: Autopilot, t: float) -> None:
    """Log the start and end of each injected fault window as events."""
    f = ap.faults
    active = {
        "gps_loss": f.gps_lost(t), "gps_glitch": f.gps_offset_ne_m(t) != (0.0, 0.0),
        "sensor_dropout": f.sensor_dropped(t), "sensor_stuck": f.sensor_stuck_at(t) is not None,
        "sensor_nan": f.sensor_nan(t), "link_outage": bool(f.outages) and any(a <= t < b for a, b in f.outages),
    }
    for kind, on in active.items():
        if on != ap._faults_active.get(kind, False):
            ap._faults_active[kind] = on
            ap.event("fault_start" if on else "fault_end", kind=kind)
