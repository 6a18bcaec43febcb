"""The agent's configuration: one frozen, validated object per concern, loaded from TOML.

Units are in the names (metres, seconds, m/s). Positions in the swarm frame are
(north_m, east_m) around the reference point. See configs/agent.toml for a
documented example of every key.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Literal

import msgspec

from shiner_uav.config import (
    ConfigError,
    config_dir,
    decode,
    load_toml,
    require_finite,
    require_non_negative,
    require_positive,
)
from shiner_uav.core.geodesy import GeoPoint
from shiner_uav.core.params import RuleParams


class _Config(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    pass


ReferenceConfig = GeoPoint
"""The swarm reference point (lat_deg, lon_deg, alt_m): origin of the shared (north, east, down) frame."""


class RuleConfig(_Config):
    """The shiner rule's constants (eq. 2-4) in metres per step, and the step period dt_s."""

    c1: float
    c2_m: float
    radius_m: float
    weight: float
    spacing_m: float
    dt_s: float = 1.0
    environment: bool = True
    social: bool = True
    sigma_const_m: float = 0.05

    def __post_init__(self) -> None:
        require_positive(self, "c1", "dt_s")
        require_non_negative(self, "c2_m", "radius_m", "weight", "spacing_m", "sigma_const_m")

    def params(self) -> RuleParams:
        """The core RuleParams these values describe."""
        return RuleParams(
            c1=self.c1, c2_m=self.c2_m, radius_m=self.radius_m, weight=self.weight,
            spacing_m=self.spacing_m, environment=self.environment, social=self.social,
            sigma_const_m=self.sigma_const_m,
        )


SensorSource = Literal["named_value", "message", "file", "command"]


class SensorConfig(_Config):
    """Where the sensor value comes from and how it maps to brightness.

    source "named_value": NAMED_VALUE_FLOAT `name`; "message": numeric `field` of MAVLink
    `message`; "file": a float read from `path` each step; "command": the first float printed
    by `command` (argv list), run each step with `command_timeout_s`.
    Mapping: brightness = gain * value + offset, or, if `table` is given ([[value, brightness],
    ...] with increasing values), linear interpolation in it (clamped at the ends).
    """

    source: SensorSource = "named_value"
    name: str = "LIGHT"
    message: str = ""
    field: str = ""
    path: str = ""
    command: list[str] = []
    command_timeout_s: float = 0.5
    gain: float = 1.0
    offset: float = 0.0
    table: list[list[float]] = []

    def __post_init__(self) -> None:
        require_finite(self, "gain", "offset")
        require_positive(self, "command_timeout_s")
        if self.source == "named_value" and not 1 <= len(self.name) <= 10:
            raise ValueError(f"`name` must be 1-10 characters (NAMED_VALUE_FLOAT), got {self.name!r}")
        if self.source == "message" and (not self.message or not self.field):
            raise ValueError("`message` and `field` are both needed for source = 'message'")
        if self.source == "file" and not self.path:
            raise ValueError("`path` is needed for source = 'file'")
        if self.source == "command" and not self.command:
            raise ValueError("`command` (an argv list) is needed for source = 'command'")
        if self.table:
            if len(self.table) < 2 or any(len(row) != 2 for row in self.table):
                raise ValueError("`table` must hold at least two [value, brightness] pairs")
            values = [row[0] for row in self.table]
            if not all(math.isfinite(v) for row in self.table for v in row):
                raise ValueError("`table` entries must be finite")
            if any(b <= a for a, b in zip(values, values[1:])):
                raise ValueError("`table` values (first column) must be strictly increasing")


class LimitsConfig(_Config):
    """Velocity setpoint limits: horizontal speed and acceleration, vertical speed and gain."""

    speed_max_mps: float = 5.0
    accel_max_mps2: float = 3.0
    vertical_speed_max_mps: float = 1.5
    vertical_gain_per_s: float = 0.8

    def __post_init__(self) -> None:
        require_positive(self, "speed_max_mps", "accel_max_mps2", "vertical_speed_max_mps", "vertical_gain_per_s")


class LayerConfig(_Config):
    """Altitude layers: `count` layers `spacing_m` apart from `base_m` (metres above home);
    vehicle `sysid` flies in layer (sysid - 1) % count. count = 0: one layer per sysid.

    Vehicles sharing a layer are kept apart horizontally by the rule's repulsion (rule.spacing_m);
    the layers themselves must be further apart than two barometers can disagree (real baro
    altitude drifts by ~1.5 m on the ground, so 1-2 m between layers is no separation)."""

    base_m: float = 10.0
    spacing_m: float = 5.0
    count: int = 4
    tolerance_m: float = 0.7

    def __post_init__(self) -> None:
        require_positive(self, "base_m", "tolerance_m")
        require_non_negative(self, "spacing_m")
        if self.count < 0:
            raise ValueError(f"`count` must be >= 0 (0: one layer per sysid), got {self.count}")

    def index(self, sysid: int) -> int:
        """The layer (0-based) of vehicle `sysid`."""
        return (sysid - 1) % self.count if self.count > 0 else sysid - 1

    def altitude_m(self, sysid: int) -> float:
        """Target relative altitude (m above home) of vehicle `sysid`."""
        return self.base_m + self.spacing_m * self.index(sysid)

    def highest_m(self, sysids: int = 255) -> float:
        """The highest layer used by sysids 1..sysids."""
        layers = min(self.count, sysids) if self.count > 0 else sysids
        return self.base_m + self.spacing_m * (layers - 1)


CELL_SUBSCRIBE_LATENCY_S = 0.5
"""Time for a new Zenoh subscription to reach the publishers (a few round trips on a radio link,
measured well under this on loopback, tests/bus/test_bus_zenoh_cells.py)."""

BARO_DRIFT_M = 1.5
"""How far a real barometer's altitude drifts on the ground before take-off (ArduCopter 4.5 SITL,
shared/notes/autopilot-protocol.md): two vehicles can disagree by twice this."""


class HardLimitsConfig(_Config):
    """Checked before taking control: refuse to fly farther than max_distance_m from the reference
    point, a layer above ceiling_m (m above home), or a vehicle outside the fence."""

    max_distance_m: float = 1000.0
    ceiling_m: float = 120.0

    def __post_init__(self) -> None:
        require_positive(self, "max_distance_m", "ceiling_m")


class HealthConfig(_Config):
    """What a healthy vehicle reports: a 3D fix with at least min_satellites (when reported), an
    EKF with an absolute horizontal position, pre-arm checks passing; reports older than
    status_stale_s (GPS_RAW_INT, SYS_STATUS, EKF_STATUS_REPORT / ESTIMATOR_STATUS) are not trusted.
    sensor_stuck_m: a sensor value exactly unchanged while the vehicle moved this far (metres, in the
    air) is a stuck sensor; 0 turns the check off (a field with flat regions, a coarse sensor)."""

    min_satellites: int = 6
    status_stale_s: float = 3.0
    sensor_stuck_m: float = 5.0

    def __post_init__(self) -> None:
        require_positive(self, "status_stale_s")
        require_non_negative(self, "sensor_stuck_m")
        if self.min_satellites < 0:
            raise ValueError(f"`min_satellites` must be >= 0, got {self.min_satellites}")


class RunConfig(_Config):
    """How long a flight swarms when the command line gives neither --steps nor --duration."""

    duration_s: float = 60.0

    def __post_init__(self) -> None:
        require_positive(self, "duration_s")


class LinkConfig(_Config):
    """The MAVLink link: `signing_key` is a file with a MAVLink 2 signing key (64 hex digits,
    32 raw bytes or a passphrase); "" = unsigned. Only the pymavlink backend signs."""

    signing_key: str = ""


class FenceConfig(_Config):
    """Horizontal fence in the swarm frame: kind none | circle | polygon; setpoints stay inside.

    circle: `center_ne_m` and `radius_m`; polygon: `vertices_ne_m` ([[north, east], ...], >= 3).
    `margin_m`: keep this far inside the boundary.
    """

    kind: Literal["none", "circle", "polygon"] = "none"
    center_ne_m: list[float] = msgspec.field(default_factory=lambda: [0.0, 0.0])
    radius_m: float = 100.0
    vertices_ne_m: list[list[float]] = []
    margin_m: float = 1.0

    def __post_init__(self) -> None:
        require_positive(self, "radius_m")
        require_non_negative(self, "margin_m")
        if len(self.center_ne_m) != 2 or not all(math.isfinite(v) for v in self.center_ne_m):
            raise ValueError("`center_ne_m` must be two finite numbers [north, east]")
        if self.kind == "circle" and self.margin_m >= self.radius_m:
            raise ValueError("`margin_m` must be smaller than `radius_m`")
        if self.kind == "polygon":
            if len(self.vertices_ne_m) < 3 or any(len(v) != 2 for v in self.vertices_ne_m):
                raise ValueError("`vertices_ne_m` must hold at least three [north, east] pairs")
            if not all(math.isfinite(x) for v in self.vertices_ne_m for x in v):
                raise ValueError("`vertices_ne_m` entries must be finite")


class BusConfig(_Config):
    """Neighbour exchange: publish rate, staleness limit, Zenoh configuration file; `insecure`:
    unsigned messages without a keyring (quick local runs only; the same as --insecure)."""

    publish_rate_hz: float = 5.0
    staleness_s: float = 2.0
    zenoh_config: str = ""  # empty: configs/zenoh/peer.json5
    insecure: bool = False
    cell_m: float = 0.0  # 0: all-to-all state/<sysid>; else cell/<i>/<j>/state/<sysid>, cells >= rule.radius_m

    def __post_init__(self) -> None:
        require_positive(self, "publish_rate_hz", "staleness_s")
        if not (math.isfinite(self.cell_m) and self.cell_m >= 0.0):
            raise ValueError(f"`bus.cell_m` must be 0 (all-to-all) or a cell size in metres, got {self.cell_m}")

    def zenoh_config_path(self) -> Path:
        """The Zenoh config file: as given (relative to the working directory), or the default."""
        if self.zenoh_config:
            return Path(self.zenoh_config)
        return config_dir() / "zenoh" / "peer.json5"


class TimeoutsConfig(_Config):
    """Every timeout of the lifecycle, in seconds."""

    connect_s: float = 30.0
    healthy_s: float = 120.0
    arm_window_s: float = 120.0
    arm_retry_s: float = 2.0
    waiting_log_s: float = 5.0
    heartbeat_lost_s: float = 3.0
    heartbeat_giveup_s: float = 60.0
    position_stale_s: float = 1.5
    sensor_stale_s: float = 3.0
    hold_then_land_s: float = 10.0
    takeoff_s: float = 60.0
    landing_s: float = 120.0
    wait_swarm_s: float = 60.0
    retry_s: float = 1.0

    def __post_init__(self) -> None:
        require_positive(
            self, "connect_s", "healthy_s", "arm_window_s", "arm_retry_s", "waiting_log_s", "heartbeat_lost_s", "heartbeat_giveup_s", "position_stale_s",
            "sensor_stale_s", "hold_then_land_s", "takeoff_s", "landing_s", "wait_swarm_s", "retry_s",
        )


class FailsafeConfig(_Config):
    """Actions: on a pilot mode change, on low battery, and at the end of the run."""

    pilot_mode_change: Literal["wait", "exit"] = "wait"
    battery_low: Literal["land", "rtl", "hold"] = "land"
    battery_low_pct: float = 20.0
    end_action: Literal["land", "rtl", "hold"] = "land"

    def __post_init__(self) -> None:
        require_non_negative(self, "battery_low_pct")


class SetpointConfig(_Config):
    """Setpoint stream: resend rate (>= 5 Hz) and PX4's pre-OFFBOARD streaming time."""

    resend_hz: float = 10.0
    px4_prestream_s: float = 1.5

    def __post_init__(self) -> None:
        require_positive(self, "resend_hz", "px4_prestream_s")
        if self.resend_hz < 5.0:
            raise ValueError(f"`resend_hz` must be >= 5 (autopilot setpoint timeouts), got {self.resend_hz}")


class TelemetryConfig(_Config):
    """Rates (Hz) the agent asks the autopilot for: position at stream_rate_hz; GPS, SYS_STATUS,
    EKF report, SYSTEM_TIME, battery and landed state at status_rate_hz."""

    stream_rate_hz: float = 10.0
    status_rate_hz: float = 2.0

    def __post_init__(self) -> None:
        require_positive(self, "stream_rate_hz", "status_rate_hz")
        for name in ("stream_rate_hz", "status_rate_hz"):
            if getattr(self, name) > 1000.0:
                raise ValueError(f"`{name}` must be <= 1000, got {getattr(self, name)}")


class AgentConfig(_Config):
    """Everything one agent needs besides its command-line identity."""

    rule: RuleConfig
    reference: ReferenceConfig | None = None  # None: from the operator's go (or, with --go now, own home)
    run: RunConfig = RunConfig()
    sensor: SensorConfig = SensorConfig()
    limits: LimitsConfig = LimitsConfig()
    hard_limits: HardLimitsConfig = HardLimitsConfig()
    health: HealthConfig = HealthConfig()
    layer: LayerConfig = LayerConfig()
    fence: FenceConfig = FenceConfig()
    bus: BusConfig = BusConfig()
    timeouts: TimeoutsConfig = TimeoutsConfig()
    failsafe: FailsafeConfig = FailsafeConfig()
    setpoint: SetpointConfig = SetpointConfig()
    telemetry: TelemetryConfig = TelemetryConfig()
    link: LinkConfig = LinkConfig()

    def __post_init__(self) -> None:
        if self.rule.dt_s * self.setpoint.resend_hz < 1.0:
            raise ValueError("`rule.dt_s` must be at least one resend period (1 / setpoint.resend_hz)")
        if 0.0 < self.bus.cell_m < self.rule.radius_m:
            raise ValueError(f"`bus.cell_m` = {self.bus.cell_m:g} m is smaller than the neighbour radius "
                             f"rule.radius_m = {self.rule.radius_m:g} m: use 0 (all-to-all) or at least the radius")

    def cell_margin_m(self) -> float:
        """How far this drone may move between two of its cell updates (one per published state) and
        while a new cell subscription propagates: its cell subscriptions reach this much beyond r."""
        return self.limits.speed_max_mps * (1.0 / self.bus.publish_rate_hz + CELL_SUBSCRIBE_LATENCY_S)


def load_agent_config(path_or_name: str | Path) -> AgentConfig:
    """Read and validate an agent TOML file (a path, or NAME under configs/agent/)."""
    table, path = load_toml(path_or_name, "agent")
    return agent_config_from_dict(table, str(path))


def agent_config_from_dict(table: dict[str, Any], where: str = "agent config") -> AgentConfig:
    """Validate a TOML table as an AgentConfig; ConfigError naming the key on failure."""
    cfg = decode(table, AgentConfig, where)
    if not isinstance(cfg, AgentConfig):  # pragma: no cover - decode guarantees the type
        raise ConfigError(f"{where}: not an agent config")
    return cfg
