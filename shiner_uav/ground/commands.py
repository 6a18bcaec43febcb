"""A swarm command from the ground: who must answer, sending until they did, and what to print.

Decided, as an operator would want:

- The vehicles expected to answer are `--sysids` if given (the command is then addressed to
  them only), else every active drone of the roster (a signed swarm knows its members), else
  every vehicle whose status was heard in the first seconds (an insecure bench run).
- The command is resent (same cmd_id; a drone that already answered answers again with the
  same ack) until every expected vehicle answered or the timeout passed.
- Success means every expected vehicle *accepted*: a refusal (with the vehicle's reason) and
  silence are both failures, and the exit status says so (EXIT_NOT_ALL). Acks from vehicles
  nobody expected are printed too (an unknown vehicle answering is worth knowing).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Awaitable, Callable, Iterable

EXIT_OK = 0
EXIT_NOT_ALL = 1  # an expected vehicle refused or did not answer (or none was expected)


def expected_sysids(sysids: Iterable[int] | None, roster: Any, heard: Iterable[int]) -> tuple[list[int], str]:
    """(sysids expected to answer, where that list came from)."""
    if sysids:
        return sorted(set(sysids)), "--sysids"
    if roster is not None:
        active = sorted(s for s, e in roster.drones.items() if not e.revoked)
        if active:
            return active, "the roster"
    return sorted(set(heard)), "the vehicles heard"


@dataclass
class CommandOutcome:
    """One command's result as the operator sees it (times in seconds after the first send)."""

    kind: str
    cmd_id: int
    expected: list[int]
    source: str
    targets: list[int] | None
    reference: tuple[float, float, float] | None
    sent_unix_s: float
    sends: int
    acks: dict[int, dict] = field(default_factory=dict)  # sysid -> accepted, detail, phase, after_s

    @property
    def accepted(self) -> list[int]:
        return sorted(s for s, a in self.acks.items() if a["accepted"] and s in self.expected)

    @property
    def refused(self) -> list[int]:
        return sorted(s for s, a in self.acks.items() if not a["accepted"] and s in self.expected)

    @property
    def silent(self) -> list[int]:
        return [s for s in self.expected if s not in self.acks]

    @property
    def unexpected(self) -> list[int]:
        return sorted(s for s in self.acks if s not in self.expected)

    @property
    def ok(self) -> bool:
        return bool(self.expected) and self.accepted == self.expected

    @property
    def exit_status(self) -> int:
        return EXIT_OK if self.ok else EXIT_NOT_ALL

    def to_json(self) -> dict:
        return {"command": self.kind, "cmd_id": self.cmd_id, "targets": self.targets,
                "reference": list(self.reference) if self.reference else None, "sent_unix_s": self.sent_unix_s,
                "sends": self.sends, "expected": self.expected, "expected_from": self.source,
                "acks": {str(s): a for s, a in sorted(self.acks.items())}, "accepted": self.accepted,
                "refused": self.refused, "silent": self.silent, "unexpected": self.unexpected, "ok": self.ok}

    def lines(self) -> list[str]:
        """The human report: one line per expected (and unexpected) vehicle, then a verdict."""
        to = "all vehicles" if self.targets is None else "sysids " + ",".join(map(str, self.targets))
        ref = "" if self.reference is None else " with reference ({:.7f}, {:.7f}, {:.1f} m)".format(*self.reference)
        out = [f"{self.kind} to {to}{ref}: sent {self.sends} time{'s' if self.sends != 1 else ''} "
               f"(cmd {self.cmd_id})"]
        for sysid in sorted(set(self.expected) | set(self.acks)):
            a = self.acks.get(sysid)
            extra = "" if sysid in self.expected else " (not expected)"
            if a is None:
                out.append(f"  sysid {sysid:>3}: NO ANSWER")
            else:
                verdict = "accepted" if a["accepted"] else "REFUSED "
                out.append(f"  sysid {sysid:>3}: {verdict} after {a['after_s']:.2f} s, phase {a['phase']}: "
                           f"{a['detail']}{extra}")
        if not self.expected:
            out.append("no vehicle expected: none in --sysids or the roster, and no status heard")
        else:
            out.append(f"{len(self.expected)} expected ({self.source}): {len(self.accepted)} accepted, "
                       f"{len(self.refused)} refused, {len(self.silent)} silent"
                       + ("" if self.ok else " -> NOT every vehicle accepted"))
        return out


async def send_command(station: Any, kind: str, expected: list[int], source: str, *,
                       targets: list[int] | None = None, reference: tuple[float, float, float] | None = None,
                       timeout_s: float = 5.0, resend_s: float = 0.5,
                       sleep: Callable[[float], Awaitable[None]] | None = None,
                       now_s: Callable[[], float] = time.monotonic,
                       unix_s: Callable[[], float] = time.time) -> CommandOutcome:
    """Send `kind` from `station` (a GroundStation) and wait for the answers (see the module
    docstring); ValueError naming the field if the command itself is not valid. `now_s` /
    `unix_s`: the station's clocks (answer times are on `now_s`)."""
    import asyncio

    heard: dict[tuple[int, int], float] = {}
    t0 = now_s()

    def note(ack: Any) -> None:
        heard.setdefault((ack.cmd_id, ack.sysid), now_s() - t0)

    station.on_ack(note)
    sent_unix = unix_s()
    result = await station.command(kind, expected, targets=targets, reference=reference, timeout_s=timeout_s,
                                   resend_s=resend_s, sleep=sleep or asyncio.sleep)
    outcome = CommandOutcome(kind, result.command.cmd_id, list(expected), source, targets, reference, sent_unix,
                             result.sends)
    for sysid, ack in result.acks.items():
        outcome.acks[sysid] = {"accepted": ack.accepted, "detail": ack.detail, "phase": ack.phase,
                               "after_s": round(heard.get((ack.cmd_id, sysid), 0.0), 3)}
    return outcome
