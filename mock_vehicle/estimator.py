"""The estimator and readiness timeline of an autopilot after power-on, on the caller's clock.

What a real autopilot knows about its position in its first minute, and after a GPS
loss, drives everything the mock reports: GPS_RAW_INT fix/satellites/HDOP, the EKF
status flags (EKF_STATUS_REPORT on ArduPilot, ESTIMATOR_STATUS on PX4), whether it has
an EKF origin and a home, the position it reports (lat = lon = 0 before the origin,
frozen while the GPS is lost), and the pre-arm readiness the flavours check.

ArduCopter 4.5.5 from a cold boot in SITL (/work/shared/notes/autopilot-protocol.md):
HEARTBEAT ~1 s, GLOBAL_POSITION_INT on request from 1.5 s, EKF flags 0x0400 at 2.5 s,
0x00a7 at 5 s, GPS fix at ~9 s, "EKF3 IMU0 origin set" ~19 s, pre-arm healthy ~22 s,
"EKF3 IMU0 is using GPS" (0x033f) at ~40 s. PX4 1.14: EKF2 fuses GNSS only after its
checks have passed for 10 s (EKF2 `_min_gps_health_time_us`), about 13 s after boot in
SITL. Every time is multiplied by MOCK_BOOT_SCALE.

GPS loss (AP_NavEKF3_Control.cpp): absolute horizontal position is lost at once
(0x10, 0x200 cleared); the filter dead-reckons for DEAD_RECKONING_S, then stops aiding
(constant position mode, "EKF3 IMU0 stopped aiding"); after the fix returns it uses the
GPS again once the fix has been good for REGAIN_S. The reported horizontal position is
frozen from the moment of the loss (GCS_Common send_global_position_int sends the last
location: "we send stale data").
"""

from __future__ import annotations

from dataclasses import dataclass

# EKF_STATUS_FLAGS (ardupilotmega.xml) / ESTIMATOR_STATUS_FLAGS (common.xml): shared low bits
ATTITUDE, VEL_HORIZ, VEL_VERT, POS_HORIZ_REL, POS_HORIZ_ABS, POS_VERT_ABS = 0x1, 0x2, 0x4, 0x8, 0x10, 0x20
CONST_POS_MODE, PRED_POS_HORIZ_REL, PRED_POS_HORIZ_ABS = 0x80, 0x100, 0x200
EKF_UNINITIALIZED = 0x400  # EKF_STATUS_FLAGS only
EKF_GPS_GLITCHING = 0x8000  # EKF_STATUS_FLAGS
ESTIMATOR_GPS_GLITCH = 0x400  # ESTIMATOR_STATUS_FLAGS

DEAD_RECKONING_S = 5.0  # inertial dead reckoning after a GPS loss before the filter stops aiding
REGAIN_S = 1.0  # good fix needed after a loss before the GPS is used again
FIX_3D = 3
NO_FIX = 1
NO_GPS = 0


@dataclass(frozen=True)
class BootTimeline:
    """Seconds after power-on at MOCK_BOOT_SCALE 1, and the flag words of each phase."""

    heartbeat_s: float  # the autopilot answers and sends HEARTBEAT
    position_msg_s: float  # GLOBAL_POSITION_INT can be sent (lat = lon = 0 until the origin)
    ekf_start_s: float  # estimator status is reported (uninitialised)
    attitude_s: float  # attitude, velocity and height estimate (constant position mode)
    gps_fix_s: float  # GPS 3-D fix
    origin_s: float  # EKF origin and home set
    sensors_ok_s: float  # IMU checks pass: pre-arm healthy in modes that need no position
    using_gps_s: float  # the EKF fuses the GPS: absolute horizontal position
    flags_uninit: int
    flags_attitude: int
    flags_using_gps: int
    glitch_flag: int
    text_ekf_start: tuple[str, ...] = ()
    text_attitude: tuple[str, ...] = ()
    text_origin: tuple[str, ...] = ()
    text_using_gps: tuple[str, ...] = ()
    text_stopped_aiding: tuple[str, ...] = ()


ARDUCOPTER_4_5 = BootTimeline(
    heartbeat_s=1.0, position_msg_s=1.5, ekf_start_s=2.5, attitude_s=5.0, gps_fix_s=9.0, origin_s=19.0,
    sensors_ok_s=22.0, using_gps_s=40.0,
    flags_uninit=EKF_UNINITIALIZED, flags_attitude=0x00A7, flags_using_gps=0x033F, glitch_flag=EKF_GPS_GLITCHING,
    text_ekf_start=("EKF3 IMU0 initialised", "AHRS: EKF3 active"),
    text_attitude=("EKF3 IMU0 tilt alignment complete", "EKF3 IMU0 MAG0 initial yaw alignment complete"),
    text_origin=("EKF3 IMU0 origin set",), text_using_gps=("EKF3 IMU0 is using GPS",),
    text_stopped_aiding=("EKF3 IMU0 stopped aiding",),
)

PX4_1_14 = BootTimeline(
    heartbeat_s=1.0, position_msg_s=13.0, ekf_start_s=1.0, attitude_s=2.0, gps_fix_s=3.0, origin_s=13.0,
    sensors_ok_s=2.0, using_gps_s=13.0,
    flags_uninit=0, flags_attitude=ATTITUDE | VEL_VERT | POS_VERT_ABS | CONST_POS_MODE, flags_using_gps=0x033F,
    glitch_flag=ESTIMATOR_GPS_GLITCH,
)


class Estimator:
    """Readiness and position knowledge of one autopilot; `update` once per tick with boot time."""

    def __init__(self, timeline: BootTimeline, scale: float = 1.0) -> None:
        self.timeline = timeline
        self.set_scale(scale)
        self.restart()

    def set_scale(self, scale: float) -> None:
        """Multiply every boot time by scale (MOCK_BOOT_SCALE); takes effect for the phases still ahead."""
        tl = self.timeline
        self._settled = False
        self.scale = scale
        self.heartbeat_s = tl.heartbeat_s * scale
        self.position_msg_s = tl.position_msg_s * scale
        self.ekf_start_s = tl.ekf_start_s * scale
        self.attitude_s = tl.attitude_s * scale
        self.gps_fix_s = tl.gps_fix_s * scale
        self.origin_s = tl.origin_s * scale
        self.sensors_ok_s = tl.sensors_ok_s * scale
        self.using_gps_s = tl.using_gps_s * scale

    def restart(self) -> None:
        """Power-on state (a reboot): no fix, no origin, no home, nothing known."""
        self.t_s = 0.0
        self.answering = False
        self.position_msg_ok = False  # GLOBAL_POSITION_INT may be sent (ArduPilot: from 1.5 s)
        self.sensors_ok = False
        self._fix_due = False  # the boot has reached the first fix (latched: a later scale change cannot undo it)
        self.started = False
        self.attitude_ok = False
        self.gps_present = False  # a fix has been seen since boot (fix type 1 rather than 0 when lost)
        self.fix = False
        self.origin_set = False
        self.using_gps = False
        self.aiding = False  # horizontal aiding (GPS or dead reckoning after a loss)
        self.glitching = False
        self._fix_since_s: float | None = None
        self._lost_since_s: float | None = None
        self._settled = False
        self.texts: list[str] = []
        self.events: list[str] = []

    # -- the clock --
    def update(self, t_s: float, gps_lost: bool, glitching: bool = False) -> None:
        """Advance to t_s seconds after boot; gps_lost: no fix now (fault). Texts and events queue up."""
        self.t_s = t_s
        if self._settled and not gps_lost and not glitching:
            return  # booted and fusing the GPS: nothing changes (the common case, kept cheap)
        tl = self.timeline
        self.answering = self.answering or t_s >= self.heartbeat_s
        self.position_msg_ok = self.position_msg_ok or t_s >= self.position_msg_s
        self.sensors_ok = self.sensors_ok or t_s >= self.sensors_ok_s
        self._fix_due = self._fix_due or t_s >= self.gps_fix_s
        if not self.started and t_s >= self.ekf_start_s:
            self.started = True
            self.texts.extend(tl.text_ekf_start)
        if not self.attitude_ok and t_s >= self.attitude_s:
            self.attitude_ok = True
            self.texts.extend(tl.text_attitude)
        fix_now = self._fix_due and not gps_lost
        if fix_now and not self.fix:
            self._fix_since_s = t_s
            self.gps_present = True
        elif not fix_now:
            self._fix_since_s = None
        self.fix = fix_now
        self.glitching = glitching and fix_now
        if not self.origin_set and fix_now and t_s >= self.origin_s:
            self.origin_set = True
            self.texts.extend(tl.text_origin)
            self.events.append("origin_set")
        if self.using_gps and not fix_now:
            self.using_gps = False
            self._lost_since_s = t_s
            self.events.append("gps_lost")
        if self.aiding and self._lost_since_s is not None and t_s - self._lost_since_s >= DEAD_RECKONING_S:
            self.aiding = False
            self.texts.extend(tl.text_stopped_aiding)
            self.events.append("stopped_aiding")
        if not self.using_gps and fix_now and self.origin_set:
            first = self._lost_since_s is None
            ready = t_s >= self.using_gps_s if first else t_s - (self._fix_since_s or t_s) >= REGAIN_S
            if ready:
                self.using_gps = True
                self.aiding = True
                self._lost_since_s = None
                self.texts.extend(tl.text_using_gps)
                self.events.append("using_gps")
        self._settled = self.using_gps and not self.glitching and t_s >= max(self.attitude_s, self.ekf_start_s)

    def take_texts(self) -> list[str]:
        """STATUSTEXTs produced since the last call."""
        out, self.texts = self.texts, []
        return out

    def take_events(self) -> list[str]:
        """Estimator events (origin_set, using_gps, gps_lost, stopped_aiding) since the last call."""
        out, self.events = self.events, []
        return out

    # -- what it knows (answering: booted far enough to talk MAVLink; sensors_ok: IMU checks pass) --
    @property
    def position_known(self) -> bool:
        """Horizontal position estimate usable for navigation (absolute or dead-reckoned)."""
        return self.using_gps or self.aiding

    def flags(self) -> int:
        """EKF/estimator status flags now (0 before the filter starts)."""
        tl = self.timeline
        if not self.started:
            return 0
        if not self.attitude_ok:
            return tl.flags_uninit
        if self.using_gps:
            flags = tl.flags_using_gps
        elif self.aiding:  # dead reckoning: relative position only
            flags = tl.flags_using_gps & ~(POS_HORIZ_ABS | PRED_POS_HORIZ_ABS)
        else:
            flags = tl.flags_attitude
        if self.glitching:
            flags |= tl.glitch_flag
        return flags

    def gps_quality(self) -> tuple[int, int, int, int]:
        """(fix_type, satellites, hdop_cm, vdop_cm) of GPS_RAW_INT now."""
        if not self.fix:
            return (NO_FIX if self.gps_present else NO_GPS), 0, 65535, 65535
        age = self.t_s - (self._fix_since_s if self._fix_since_s is not None else self.t_s)
        k = min(1.0, age / 10.0)  # the constellation fills in over about 10 s
        return FIX_3D, int(round(6 + 6 * k)), int(round(180 - 100 * k)), int(round(250 - 110 * k))

    def variances(self) -> tuple[float, float, float]:
        """(velocity, horizontal position, vertical position) test ratios of the filter, 0..~2."""
        if not self.attitude_ok:
            return 0.0, 0.0, 0.0
        if self.using_gps:
            return 0.03, 0.02, 0.02
        if self._lost_since_s is not None:
            grow = min(2.0, 0.1 + 0.15 * (self.t_s - self._lost_since_s))
            return grow, grow, 0.05
        return 0.05, 0.0, 0.05
