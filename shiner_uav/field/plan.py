"""What a scenario does to the flight, and what must come of it: the fault plan, the expectations, the verdict's thresholds.

- `[faults]`: what the field test itself does: `[[faults.inject]]` actions played by
  the fault injector (SIGKILL an agent, a pilot's mode change or landing over the
  GCS link, the Zenoh router killed and started again), and `[faults.agent.N]`
  (or `.all`) the agents' hidden fault flags (clock offset, bus receive loss).
  Faults of the autopilot and its links are the mock's own: `[mock.faults]`.
- `[[expect]]`: the consequences that must happen (`what` = failsafe, autopilot,
  exit, gcs_landed, record_gap, arms_max, yields, neighbours_back, positions_true,
  uses_neighbours, fault_hit, verdict_fails). Each is asserted; a failsafe or an
  autopilot event of a vehicle is unexpected unless an expectation names it.
- `[verdict]`: the threshold of each named check of the verdict.
"""

from __future__ import annotations

import math
from typing import Literal, Union

import msgspec


class _Struct(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    pass


CHECKS = ("completed", "landed", "failsafes", "neighbours", "converged", "deadlines", "records", "commands", "held",
          "attacked", "attack_states", "attack_commands", "attack_neighbours", "expected")
"""The verdict's named checks, in the order they are reported ("held": only with a planned hold; the
attack checks: only in a scenario with an `[attack]`, shiner_uav.field.attack)."""

INJECT_ACTIONS = ("agent_kill", "set_mode", "gcs_land", "router_kill", "router_start")


class Injection(_Struct):
    """One action of the fault injector.

    Fires when vehicle `sysid` has reported step `at_step` (sysid 0: the slowest live agent),
    plus `after_s`; without `at_step`, `after_s` after the previous injection fired.
    agent_kill: SIGKILL the agent (the ground station then lands its vehicle); set_mode: a
    pilot's DO_SET_MODE to `mode` over the vehicle's GCS link; gcs_land: a pilot's NAV_LAND;
    router_kill / router_start: the Zenoh router process (needs zenoh = "router").
    """

    action: Literal["agent_kill", "set_mode", "gcs_land", "router_kill", "router_start"]
    sysid: int = 0
    at_step: int | None = None
    after_s: float = 0.0
    mode: str = ""

    def __post_init__(self) -> None:
        if not 0 <= self.sysid <= 255:
            raise ValueError(f"`sysid` must be 0-255, got {self.sysid}")
        if self.at_step is not None and self.at_step < 0:
            raise ValueError(f"`at_step` must be >= 0, got {self.at_step}")
        if not (math.isfinite(self.after_s) and self.after_s >= 0):
            raise ValueError(f"`after_s` must be >= 0, got {self.after_s}")
        if self.action in ("agent_kill", "set_mode", "gcs_land") and self.sysid == 0:
            raise ValueError(f"`{self.action}` needs the `sysid` of its vehicle")
        if self.action == "set_mode" and not self.mode:
            raise ValueError("`set_mode` needs a `mode` (e.g. \"LOITER\")")


class AgentFaults(_Struct):
    """The agent's hidden fault flags: --fault-clock-offset-s and --fault-bus-rx-loss."""

    clock_offset_s: float = 0.0
    bus_rx_loss: float = 0.0

    def __post_init__(self) -> None:
        if not math.isfinite(self.clock_offset_s) or abs(self.clock_offset_s) > 3600:
            raise ValueError(f"`clock_offset_s` must be within +-3600 s, got {self.clock_offset_s}")
        if not 0.0 <= self.bus_rx_loss <= 1.0:
            raise ValueError(f"`bus_rx_loss` must be a probability in [0, 1], got {self.bus_rx_loss}")

    @property
    def active(self) -> bool:
        return bool(self.clock_offset_s or self.bus_rx_loss)


class FaultPlan(_Struct):
    """The field test's own faults: injections in order, and agent fault flags per vehicle (`all` or a sysid)."""

    inject: list[Injection] = []
    agent: dict[str, AgentFaults] = {}

    def __post_init__(self) -> None:
        if self.inject and self.inject[0].at_step is None:
            raise ValueError("the first `[[faults.inject]]` needs `at_step` (the others may follow it by `after_s`)")
        for key in self.agent:
            if key != "all" and not (key.isdigit() and 1 <= int(key) <= 255):
                raise ValueError(f"`faults.agent.{key}` must be `all` or a sysid 1-255")

    def agent_faults(self, sysid: int) -> AgentFaults:
        """The fault flags of agent `sysid` (its own table over `all`)."""
        base = self.agent.get("all", AgentFaults())
        own = self.agent.get(str(sysid))
        if own is None:
            return base
        return AgentFaults(clock_offset_s=own.clock_offset_s or base.clock_offset_s,
                           bus_rx_loss=own.bus_rx_loss or base.bus_rx_loss)

    def sysids(self) -> set[int]:
        """Vehicles the plan names."""
        return {j.sysid for j in self.inject if j.sysid} | {int(k) for k in self.agent if k.isdigit()}


# -- expectations -------------------------------------------------------------------------------------


class _Expect(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True, tag_field="what"):
    sysid: int = 0  # 0: any vehicle (where that makes sense)


class ExpectFailsafe(_Expect, tag="failsafe"):
    """An agent failsafe of `kind` ("": any kind) and `action` ("": any) on `sysid`; required unless
    required = false."""

    kind: str = ""
    action: str = ""
    required: bool = True


class ExpectAutopilot(_Expect, tag="autopilot"):
    """A mock autopilot event (guided_timeout, offboard_loss, battery_low, ...) on `sysid`; with `after`,
    only after that injection fired."""

    event: str
    required: bool = True
    after: str = ""


class ExpectExit(_Expect, tag="exit"):
    """Agent `sysid` exits with one of `codes`; `finishes`: it must also report every step."""

    codes: list[int]
    finishes: bool = False


class ExpectGcsLanded(_Expect, tag="gcs_landed"):
    """The ground station landed vehicle `sysid` (NAV_LAND accepted)."""


class ExpectRecordGap(_Expect, tag="record_gap"):
    """The flight record of `sysid` shows a pause of at least min_s between two consecutive steps."""

    min_s: float


class ExpectArmsMax(_Expect, tag="arms_max"):
    """Vehicle `sysid` is armed at most `count` times (never re-armed, e.g. in the air after a reboot)."""

    count: int = 1


class ExpectYields(_Expect, tag="yields"):
    """Agent `sysid` steps no more once the injection `after` (e.g. set_mode) hit its vehicle."""

    after: str = "set_mode"


class ExpectNeighboursBack(_Expect, tag="neighbours_back"):
    """After the injection `after` (router_start), every agent still stepping hears a neighbour within within_s."""

    after: str = "router_start"
    within_s: float = 15.0


class ExpectPositionsTrue(_Expect, tag="positions_true"):
    """Every step of `sysid` was computed from a position within tolerance_m of the ground truth."""

    tolerance_m: float = 5.0


class ExpectUsesNeighbours(_Expect, tag="uses_neighbours"):
    """Agent `sysid` used at least min_mean neighbours per step on average."""

    min_mean: float = 1.0


class ExpectFaultHit(_Expect, tag="fault_hit"):
    """The mock's fault window of `kind` (fault_start / fault_end events) on `sysid` overlapped its swarming:
    it began while the vehicle swarmed, or before and was still on when it swarmed."""

    kind: str


class ExpectVerdictFails(_Expect, tag="verdict_fails"):
    """These checks of the verdict fail (the run proves the verdict can fail); the checks of may_also_fail
    may fail too, as a consequence; every other check must pass."""

    checks: list[str]
    may_also_fail: list[str] = []

    def __post_init__(self) -> None:
        unknown = [c for c in self.checks + self.may_also_fail if c not in CHECKS or c == "expected"]
        if unknown or not self.checks:
            raise ValueError(f"`checks` must name checks of the verdict ({', '.join(CHECKS[:-1])}), got {unknown}")


Expectation = Union[ExpectFailsafe, ExpectAutopilot, ExpectExit, ExpectGcsLanded, ExpectRecordGap, ExpectArmsMax,
                    ExpectYields, ExpectNeighboursBack, ExpectPositionsTrue, ExpectUsesNeighbours, ExpectFaultHit,
                    ExpectVerdictFails]


def exit_expectations(expect: list[Expectation]) -> dict[int, ExpectExit]:
    """sysid -> its exit expectation (vehicles not listed must exit 0 after every step)."""
    return {e.sysid: e for e in expect if isinstance(e, ExpectExit)}


# -- verdict thresholds -------------------------------------------------------------------------------


class VerdictConfig(_Struct):
    """The threshold of each check of the verdict (see CHECKS).

    landed_fraction_min: vehicles landed and disarmed at the end (1.0: all);
    unexpected_max: failsafes, autopilot timeouts and agent exits no expectation names;
    neighbours_mean_min: mean neighbours a vehicle used per step, over every step of the run;
    convergence: "envelope" (end median distance to the darkest point within the flown simulator's
    min-max over the scenario's envelope_seeds and the run's own seed) or "margin" (end median at
    least convergence_margin_m below the start's);
    deadline_miss_fraction_max: steps late by more than a resend period;
    record_position_tolerance_m: each recorded step's own position against the ground truth;
    truth_gap_max_s: the longest gap in a vehicle's ground truth while it was stepping;
    hold_stop_within_s / hold_stop_speed_mps: after an operator's hold every vehicle's true
    horizontal speed is below hold_stop_speed_mps from hold_stop_within_s after the hold was sent
    until the resume.
    """

    landed_fraction_min: float = 1.0
    unexpected_max: int = 0
    neighbours_mean_min: float = 1.0
    convergence: Literal["envelope", "margin"] = "margin"
    convergence_margin_m: float = 0.0
    deadline_miss_fraction_max: float = 0.02
    record_position_tolerance_m: float = 3.0
    truth_gap_max_s: float = 1.0
    hold_stop_within_s: float = 2.0
    hold_stop_speed_mps: float = 0.3

    def __post_init__(self) -> None:
        for name in ("landed_fraction_min", "deadline_miss_fraction_max"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"`{name}` must be a fraction in [0, 1], got {value}")
        for name in ("neighbours_mean_min", "convergence_margin_m", "record_position_tolerance_m", "truth_gap_max_s",
                     "hold_stop_within_s", "hold_stop_speed_mps"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"`{name}` must be >= 0, got {value}")
        if self.unexpected_max < 0:
            raise ValueError(f"`unexpected_max` must be >= 0, got {self.unexpected_max}")
