"""The preflight checklist: what was found on the bench (Facts), one Check per item, the report.

`run_checks(facts)` is pure: the facts go in (gathered by preflight_gather.py from the autopilot,
the sensor and the bus), a list of Checks comes out, each PASS, WARN or FAIL with a one-line
detail that names the parameter or the number. The operator's rule, decided here:

- FAIL: the flight would be unsafe or would not start (the agent would refuse, the autopilot
  would keep flying blind, the swarm could not be told apart or stopped). The exit status is
  non-zero on any FAIL.
- WARN: flyable, but a second line of defence is missing or could not be checked (ArduPilot's
  own fence is off by default, a bench vehicle has no neighbours, the bus was not checked).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

PASS, WARN, FAIL = "PASS", "WARN", "FAIL"


@dataclass(frozen=True)
class Check:
    """One item of the checklist."""

    name: str
    verdict: str  # PASS | WARN | FAIL
    detail: str


@dataclass
class SensorFacts:
    """The sensor readings of the measurement window."""

    source: str  # what was read, e.g. "NAMED_VALUE_FLOAT 'LIGHT'", "file /run/shiner/light"
    values: list[float] = field(default_factory=list)  # finite readings, in order
    bad: int = 0  # non-finite readings (NaN, inf)
    window_s: float = 0.0


@dataclass
class BusFacts:
    """What the swarm bus showed during the window (None in Facts: not checked)."""

    swarm: str
    secure: bool
    description: str  # the keyring / insecure line
    keyring_problem: str = ""  # why this drone's keys cannot be used ("" if fine)
    keyring_warning: str = ""  # usable, but something an operator should fix
    others: dict[int, str] = field(default_factory=dict)  # other sysids heard -> "state"/"status"/"state, status"
    own_heard: list[tuple[float | None, float | None]] = field(default_factory=list)  # (lat, lon) of sysid N heard
    rejected: int = 0  # payloads the verifier refused
    window_s: float = 0.0


@dataclass
class SigningFacts:
    """MAVLink signing: the key the agent will use (source, "" for none) and what the vehicle sent."""

    source: str = ""
    keyring_has_key: bool = False
    signed: int = 0
    unsigned: int = 0


@dataclass
class Facts:
    """Everything the checks look at (see preflight_gather.py for where each comes from)."""

    sysid: int
    connect: str
    cfg: Any  # AgentConfig
    reference: Any = None  # GeoPoint or None
    heartbeat: bool = False
    flavour: str | None = None
    mode: str = ""
    armed: bool = False
    other_autopilots: dict[int, int] = field(default_factory=dict)
    connect_error: str = ""
    params: dict[str, float | None] = field(default_factory=dict)
    streams: dict[str, tuple[float, float]] = field(default_factory=dict)  # name -> (requested, measured) Hz
    stream_error: str = ""
    sensor: SensorFacts | None = None
    gps_fix: int = 0
    satellites: int | None = None
    hdop: float | None = None
    ekf_flags: int | None = None
    prearm_ok: bool | None = None
    arming_text: str = ""
    lat_deg: float = float("nan")
    lon_deg: float = float("nan")
    alt_amsl_m: float = float("nan")
    relative_alt_m: float = float("nan")
    clock_offset_s: float | None = None  # the companion's clock minus the autopilot's GPS time
    clock_tolerance_s: float = 1.0
    waited_s: float = 0.0
    bus: BusFacts | None = None
    signing: SigningFacts = field(default_factory=SigningFacts)


def run_checks(facts: Facts) -> list[Check]:
    """Every item, in checklist order."""
    from shiner_uav.ground import checks_autopilot as ap
    from shiner_uav.ground import checks_live as live

    out = [live.heartbeat(facts), ap.sysid(facts), live.armed(facts), ap.setpoint_timeout(facts), ap.fence(facts),
           ap.battery_failsafe(facts), live.streams(facts), live.sensor(facts), live.gps(facts), live.ekf(facts),
           live.prearm(facts), live.reference(facts), live.ceiling(facts), live.clock(facts),
           live.bus_security(facts), live.neighbours(facts), live.duplicate_sysid(facts), live.mavlink_signing(facts)]
    return out


def exit_status(checks: list[Check]) -> int:
    """0 with no FAIL (WARNs allowed), 1 otherwise."""
    return 1 if any(c.verdict == FAIL for c in checks) else 0


def verdict_line(checks: list[Check]) -> str:
    counts = {v: sum(1 for c in checks if c.verdict == v) for v in (PASS, WARN, FAIL)}
    head = f"{len(checks)} checks: {counts[PASS]} PASS, {counts[WARN]} WARN, {counts[FAIL]} FAIL"
    if counts[FAIL]:
        failed = ", ".join(c.name for c in checks if c.verdict == FAIL)
        return f"{head} -> NOT READY: fix {failed}"
    return f"{head} -> ready" + (" (read the WARNs)" if counts[WARN] else "")


def text_report(facts: Facts, checks: list[Check]) -> str:
    """The checklist as text: a header, one line per check, the verdict."""
    flavour = {"ardupilot": "ArduPilot", "px4": "PX4"}.get(facts.flavour or "", "no autopilot")
    lines = [f"preflight of sysid {facts.sysid} on {facts.connect} ({flavour})"]
    width = max(len(c.name) for c in checks)
    for c in checks:
        lines.append(f"  {c.verdict}  {c.name:<{width}}  {c.detail}")
    lines.append(verdict_line(checks))
    return "\n".join(lines)


def json_report(facts: Facts, checks: list[Check]) -> dict:
    """The checklist as a JSON-ready dict."""
    return {"sysid": facts.sysid, "connect": facts.connect, "autopilot": facts.flavour,
            "checks": [asdict(c) for c in checks], "ok": exit_status(checks) == 0,
            "verdict": verdict_line(checks), "params": facts.params,
            "streams": {k: {"requested_hz": r, "measured_hz": round(m, 2)} for k, (r, m) in facts.streams.items()},
            "clock_offset_s": facts.clock_offset_s}
