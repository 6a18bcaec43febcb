"""Flight control of one vehicle: what each mode does with the airframe, per tick.

Take-off climb, guided/offboard targets (velocity targets time out after GUID_TIMEOUT:
ArduCopter mode_guided.cpp; PX4 offboard loss after COM_OF_LOSS_T), LAND (descend at
the flavour's land rate, touchdown detection), RTL (climb, return, loiter, land or
hold final altitude: ArduCopter mode_rtl.cpp, PX4 rtl), BRAKE and hold. Reads the
vehicle's parameters through the flavour; commands the physics Body.
"""

from __future__ import annotations

import math
from collections import deque
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as mavlink

if TYPE_CHECKING:
    from mock_vehicle.autopilot import Autopilot

Vec3 = tuple[float, float, float]


class FlightControl:
    """Targets and phases of the current mode; `update(dt)` commands the body."""

    def __init__(self, ap: Autopilot) -> None:
        self.ap = ap
        self.sp_kind = "none"  # none | vel | pos | posvel
        self.sp_vel: Vec3 = (0.0, 0.0, 0.0)
        self.sp_pos: Vec3 | None = None
        self.sp_time_s: float | None = None
        self.sp_times: deque[float] = deque(maxlen=8)
        self.pending_sp: tuple[str, Vec3, Vec3 | None] | None = None  # PX4: last setpoint, flown in OFFBOARD
        self.guided_timed_out = False
        self.offboard_lost = False
        self.hold_ned: Vec3 | None = None
        self.takeoff_down: float | None = None
        self.takeoff_rate = 1.0
        self.rtl_phase = ""
        self.rtl_phase_s = 0.0
        self.rtl_down = 0.0
        self.rtl_from = (0.0, 0.0)
        self.brake_done = False
        self.yaw_rad = 0.0
        self.landed_since_s: float | None = None

    # -- helpers --
    def pos(self) -> Vec3:
        return self.ap.body.position_ned_m

    def stopping_point(self) -> Vec3:
        """Where the vehicle stops braking at its acceleration limit, NED m."""
        n, e, d = self.pos()
        vn, ve, _ = self.ap.body.velocity_ned_mps
        a = max(0.5, float(self.ap.body.fleet.accel_xy[self.ap.body.i]))
        k = math.hypot(vn, ve) / (2 * a)
        return (n + vn * k, e + ve * k, d)

    def set_target(self, kind: str, vel: Vec3, pos: Vec3 | None) -> None:
        """A guided/offboard target (true NED, origin frame)."""
        self.sp_kind, self.sp_vel, self.sp_pos = kind, vel, pos
        self.sp_time_s = self.ap.now_s
        self.guided_timed_out = False
        self.takeoff_down = None

    def stop(self) -> None:
        """Guided stop at the stopping point (ArduPilot: invalid input stops the vehicle)."""
        if not self.ap.landed:
            self.set_target("pos", (0.0, 0.0, 0.0), self.stopping_point())

    def offboard_signal(self) -> bool:
        """PX4 offboardCheck.cpp: a setpoint received within the last COM_OF_LOSS_T seconds."""
        return bool(self.sp_times) and self.ap.now_s - self.sp_times[-1] < self.ap.p("COM_OF_LOSS_T")

    # -- mode entry --
    def enter(self, behaviour: str) -> None:
        """Reset the targets for a new mode with this behaviour."""
        ap = self.ap
        self.rtl_phase = ""
        self.brake_done = False
        if behaviour not in ("guided", "offboard") or ap.landed:
            self.sp_kind = "none"
        if not ap.landed:
            self.takeoff_down = None
        self.hold_ned = self.stopping_point() if not ap.landed else None
        if behaviour == "guided" and not ap.landed:
            self.set_target("pos", (0.0, 0.0, 0.0), self.hold_ned)
        if behaviour == "offboard":
            self.offboard_lost = False
            if self.pending_sp is not None:
                kind, vel, pos = self.pending_sp
                self.set_target(kind, vel, pos)
                self.sp_time_s = self.sp_times[-1] if self.sp_times else ap.now_s
            else:
                self.sp_kind = "pos" if not ap.landed else "none"
                self.sp_pos = self.stopping_point()
        if behaviour == "rtl" and not ap.landed:
            home = ap.home_ned or self.pos()
            n, e, _ = self.hold_ned or self.pos()
            rtl_alt = ap.flavour.rtl_alt_m(ap)
            self.rtl_down = min(self.pos()[2], home[2] - rtl_alt) if rtl_alt > 0 else self.pos()[2]
            self.rtl_from = (n, e)
            self.rtl_phase = "climb"
            self.rtl_phase_s = ap.now_s

    def start_takeoff(self, target_down: float, rate_mps: float, alt_m: float | None) -> None:
        """Climb vertically to target_down (NED m) at rate_mps."""
        n, e, _ = self.pos()
        self.takeoff_down = target_down
        self.takeoff_rate = rate_mps
        self.hold_ned = (n, e, target_down)
        self.sp_kind = "none"
        self.ap.took_off(alt_m)

    # -- per tick --
    def update_landing(self) -> None:
        """Touchdown detection: on the ground, not climbing, for 0.3 s."""
        ap = self.ap
        if not ap.armed:
            ap.landed = True
            return
        if ap.landed:
            return
        if ap.body.on_ground and ap.body.velocity_ned_mps[2] >= -0.05 and self._descending_or_idle():
            if self.landed_since_s is None:
                self.landed_since_s = ap.now_s
            elif ap.now_s - self.landed_since_s >= 0.3:
                ap.landed = True
                ap.ground_since_s = self.landed_since_s
                self.sp_kind = "none"
                self.takeoff_down = None
                ap.event("land")
        else:
            self.landed_since_s = None

    def _descending_or_idle(self) -> bool:
        if self.takeoff_down is not None:
            return False
        body = self.ap.body
        return body.fleet.target_vel[body.i, 2] >= 0.0 or self.ap.behaviour == "land" or self.rtl_phase == "land"

    def climb_rate(self, target_down: float, rate_mps: float) -> float:
        """Signed vertical speed towards target_down that can stop at the acceleration limit."""
        err = target_down - self.pos()[2]
        fleet, i = self.ap.body.fleet, self.ap.body.i
        room = max(0.0, abs(err) - abs(float(fleet.vel[i, 2])) * float(fleet.tau[i]))
        speed = min(rate_mps, 1.5 * abs(err), math.sqrt(1.6 * float(fleet.accel_z[i]) * room))
        return math.copysign(speed, err)

    def update(self, dt: float) -> None:
        """Command the body for the current mode."""
        ap, body = self.ap, self.ap.body
        if not ap.armed:
            body.set_motors(False)
            body.command((0.0, 0.0, 0.0))
            return
        body.set_motors(True)
        if ap.landed:
            body.command((0.0, 0.0, 0.0))
            return
        if self.takeoff_down is not None:
            n, e, _ = self.hold_ned or self.pos()
            body.command((0.0, 0.0, self.climb_rate(self.takeoff_down, self.takeoff_rate)), (n, e, math.nan))
            if abs(self.pos()[2] - self.takeoff_down) < 0.15:
                self.hold_ned = (n, e, self.takeoff_down)
                self.takeoff_down = None
                if ap.behaviour == "guided":
                    self.set_target("pos", (0.0, 0.0, 0.0), self.hold_ned)
                ap.flavour.takeoff_complete(ap)
            return
        behaviour = ap.behaviour
        if behaviour in ("guided", "offboard"):
            self._guided(dt)
        elif behaviour == "land":
            n, e, _ = self.hold_ned or self.pos()
            body.command((0.0, 0.0, ap.flavour.land_rate_mps(ap, body.ground_down_m - self.pos()[2])), (n, e, math.nan))
        elif behaviour == "rtl":
            self._rtl()
        elif behaviour == "brake" and not self.brake_done:
            body.command((0.0, 0.0, 0.0))
            vn, ve, _ = body.velocity_ned_mps
            if math.hypot(vn, ve) < 0.2:
                self.brake_done = True
                self.hold_ned = self.pos()
        else:  # hold, hover, a finished brake
            if self.hold_ned is None:
                self.hold_ned = self.pos()
            body.command((0.0, 0.0, 0.0), self.hold_ned)

    def _guided(self, dt: float) -> None:
        ap, body = self.ap, self.ap.body
        kind = self.sp_kind
        age = ap.now_s - (self.sp_time_s if self.sp_time_s is not None else ap.now_s)
        if ap.behaviour == "offboard":
            if kind != "none" and age > ap.p("COM_OF_LOSS_T") and not self.offboard_lost:
                self.offboard_lost = True
                ap.flavour.offboard_lost(ap)
                return
        elif kind in ("vel", "posvel") and age > ap.p("GUID_TIMEOUT") and not self.guided_timed_out:
            # mode_guided.cpp: velocity targets older than GUID_TIMEOUT are zeroed -> brake to a hover
            self.guided_timed_out = True
            self.sp_vel = (0.0, 0.0, 0.0)
            ap.event("guided_timeout", age_s=round(age, 3))
        if kind == "vel":
            body.command(self.sp_vel)
        elif kind == "posvel" and self.sp_pos is not None:
            vn, ve, vd = self.sp_vel
            n, e, d = self.sp_pos
            self.sp_pos = (n + vn * dt, e + ve * dt, d + vd * dt)
            body.command(self.sp_vel, self.sp_pos)
        elif kind == "pos" and self.sp_pos is not None:
            body.command((0.0, 0.0, 0.0), self.sp_pos)
        else:
            if self.hold_ned is None:
                self.hold_ned = self.pos()
            body.command((0.0, 0.0, 0.0), self.hold_ned)

    def _rtl(self) -> None:
        ap, body = self.ap, self.ap.body
        home = ap.home_ned or self.pos()
        n, e, d = self.pos()
        climb, descent = float(body.fleet.climb[body.i]), float(body.fleet.descent[body.i])
        phase = self.rtl_phase
        if phase == "climb":
            fn, fe = self.rtl_from
            body.command((0.0, 0.0, self.climb_rate(self.rtl_down, climb)), (fn, fe, math.nan))
            if abs(d - self.rtl_down) < 0.3:
                self.rtl_phase = "return" if math.hypot(n - home[0], e - home[1]) > 1.0 else "loiter"
                self.rtl_phase_s = ap.now_s
        elif phase == "return":
            body.command((0.0, 0.0, 0.0), (home[0], home[1], self.rtl_down))
            if math.hypot(n - home[0], e - home[1]) < 1.0:
                self.rtl_phase = "loiter"
                self.rtl_phase_s = ap.now_s
        elif phase == "loiter":
            descend = ap.flavour.rtl_descend_m(ap)
            if descend is not None and self.rtl_down < home[2] - descend:
                self.rtl_down = home[2] - descend
            body.command((0.0, 0.0, self.climb_rate(self.rtl_down, descent)), (home[0], home[1], math.nan))
            wait = ap.flavour.rtl_loiter_s(ap)
            if wait is None or abs(d - self.rtl_down) > 0.3:
                return
            if ap.now_s - self.rtl_phase_s >= wait:
                self.rtl_phase = "final" if ap.flavour.rtl_final_m(ap) > 0 else "land"
        elif phase == "final":
            final_down = home[2] - ap.flavour.rtl_final_m(ap)
            body.command((0.0, 0.0, self.climb_rate(final_down, descent)), (home[0], home[1], math.nan))
        elif phase == "land":
            body.command((0.0, 0.0, ap.flavour.land_rate_mps(ap, body.ground_down_m - d)), (home[0], home[1], math.nan))

    def landed_state(self) -> int:
        """EXTENDED_SYS_STATE.landed_state."""
        if self.ap.landed:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.takeoff_down is not None:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if self.ap.behaviour == "land" or self.rtl_phase == "land":
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR
