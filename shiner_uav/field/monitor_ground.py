"""The flight monitor's phases of the operator's ground station (a mixin of shiner_uav.field.monitor).

Provisioning MAVLink signing before any agent starts (--secure), the wait for the go (every
running agent on the ground waiting for it; the attacker started then, in the attack scenario),
and the outcomes of the commands. Sans-IO like the rest of the monitor: the state it uses is the
FlightMonitor's, the decisions go out in `out`.
"""

from __future__ import annotations

from typing import Any

from shiner_uav.field.decisions import Decision, Note, SpawnAttacker
from shiner_uav.field.operator import SendCommand, command_line
from shiner_uav.field.output import ids_text


class GroundPhases:
    """Mixed into FlightMonitor (see the module docstring)."""

    def signing_done(self, ok: bool, detail: str, now_s: float) -> list[Decision]:
        """Every vehicle's MAVLink signing key was (ok) or was not provisioned."""
        out: list[Decision] = [Note(f"MAVLink signing: {detail}")]
        if ok:
            self._signed = True
        else:
            self._abort(now_s, 0, "signing", f"MAVLink signing not provisioned: {detail}", out)
        return out + self.tick(now_s)

    def command_done(self, d: SendCommand, sent_s: float, outcome: dict[str, Any], now_s: float) -> list[Decision]:
        """The answers to a command are in (`outcome`: CommandOutcome.to_json())."""
        assert self.operator is not None
        record = self.operator.done(d, sent_s - self._start_s, outcome, {
            i: t - self._start_s for i, t in self._exit_at.items()})
        self.state.commands.append(record)
        return [Note(command_line(record))] + self.tick(now_s)

    def operations_failed(self, what: str, detail: str, now_s: float) -> list[Decision]:
        """Something the orchestrator had to do for the operator failed (its ground station would not
        open, a command could not be sent): the flight ends early, as it would for the operator."""
        out: list[Decision] = []
        self._abort(now_s, 0, what, detail, out)
        return out + self.tick(now_s)

    def _tick_signing(self, now_s: float, out: list[Decision]) -> None:
        if self.abort_reason:
            self._stop_world(out, self.abort_reason)
        elif self._signed:
            self._mark("signing_provisioned", now_s, out)
            self._after_mocks(now_s, out)

    def _tick_go(self, now_s: float, out: list[Decision]) -> None:
        """Every running agent waits for the go on the ground: (the attacker, then) the go."""
        assert self.operator is not None
        if self.abort_reason:
            self._enter_stopping_agents(now_s, out)
            return
        live = self.live()
        if self.attack and not self._attacker and live and len(self.operator.waiting(self.state, live)) == len(live):
            self._attacker = True
            out.append(SpawnAttacker())
        go = self.operator.go(now_s, self.state, live)
        if go is None and now_s - self._since > self.timeouts.takeoff_s:
            slow = [i for i in live if i not in self.operator.waiting(self.state, live)]
            if slow:
                self._fail(now_s, slow[0], "take-off timeout",
                           f"take-off timeout: {len(slow)} vehicle(s) not waiting for the go after "
                           f"{self.timeouts.takeoff_s:g} s (sysid {ids_text(slow)})", out)
                self._stop(slow, "take-off timeout", out)
            go = self.operator.go_partial(now_s, self.state, live, "the others waited for the go "
                                          f"{self.timeouts.takeoff_s:g} s")
            self._since = now_s
        if go is not None:
            out.append(go)
            self._mark("go", now_s, out)
            self._enter("taking off", now_s)
