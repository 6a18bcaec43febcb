"""The attack scenario's hostile process, and the proof that the swarm flew as if it were not there.

The attacker is `python -m shiner_uav.bus.attack` (shiner_uav/bus/attack.py: phantom neighbours
beside each drone, a real sysid impersonated with a huge sequence number, replays of captured
genuine messages, forged land and go commands, a flood of the state keys), started beside the
swarm once every agent waits for the go; it writes attack.json (what it sent, the phantom
sysids, its time window, the flood rate it achieved). It holds no key: it is any host on the
swarm's network. Judged from the flight records, the acks heard on the bus and the agents' own
logs and counters (`judge`), one verdict check per claim:

attacked          the attack happened: attack.json written, every real drone heard, and its
                  window covered the steps (else the run proves nothing)
attack_states     no attacker state in any step: every neighbour a step was offered is a real
                  sysid, with a genuine sequence number (not the impersonator's 2^62 and up, never
                  going back: no replay) at the place the ground truth had that vehicle
attack_commands   no forged command obeyed: no ack to a command the orchestrator did not send, no
                  command handled beyond the genuine ones, no take-off before the genuine go and
                  no landing before the genuine land
attack_neighbours every real neighbour still heard: each step was offered the genuine state of
                  every other vehicle stepping at the time (at least heard_fraction_min of them)

The rejections by kind (the agents' bus, neighbour-table and command counters from their
"stats" event at exit) go into summary.json beside these checks.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from shiner_uav.field.flightrecords import read_steps
from shiner_uav.field.records import FieldState, Truth

IMPERSONATION_SEQ = 2**61
"""A sequence number at or above this is the impersonator's (it counts from 2^62; a real drone
publishing at 5 Hz reaches 2^61 after 10^10 years)."""


class AttackSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """`[attack]` of a scenario: the hostile process's knobs and what the judgement tolerates.

    Its duration is go_after_s (operator) + takeoff_s + the steps + the planned commands' delays +
    tail_s. neighbour_tolerance_m: a neighbour's state against the ground truth (the impersonator
    puts it 20 m off). heard_fraction_min: of the (step, other vehicle stepping then) pairs, how
    many must have had that vehicle's genuine state.
    """

    flood_rate_hz: float = 10_000.0
    phantom_offset_m: float = 20.0
    phantom_base: int = 200
    takeoff_s: float = 25.0
    tail_s: float = 10.0
    neighbour_tolerance_m: float = 5.0
    heard_fraction_min: float = 0.9
    covered_fraction_min: float = 0.9
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("flood_rate_hz", "phantom_offset_m", "takeoff_s", "tail_s", "neighbour_tolerance_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"`{name}` must be >= 0, got {value}")
        for name in ("heard_fraction_min", "covered_fraction_min"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"`{name}` must be a fraction in [0, 1], got {getattr(self, name)}")
        if not 1 <= self.phantom_base <= 255:
            raise ValueError(f"`phantom_base` must be a sysid 1-255, got {self.phantom_base}")

    def duration_s(self, scenario_spec: Any, steps: int) -> float:
        """How long the attack lasts: from before the go to tail_s after the last step."""
        op = scenario_spec.operator
        planned = sum(c.after_s for c in op.commands)
        return op.go_after_s + self.takeoff_s + steps * scenario_spec.rule.dt_s + planned + self.tail_s


def attacker_argv(python: str, settings: AttackSettings, swarm: str, duration_s: float, out: Path,
                  zenoh_config: str | None, wait_s: float = 30.0) -> list[str]:
    """The hostile process's command line (no keyring: it holds no key). `wait_s`: how long it listens
    for the swarm before it attacks anyway, blind (as when TLS keeps it out)."""
    argv = [python, "-m", "shiner_uav.bus.attack", "--swarm", swarm, "--duration", f"{duration_s:g}",
            "--flood-rate", f"{settings.flood_rate_hz:g}", "--phantom-base", str(settings.phantom_base),
            "--phantom-offset-m", f"{settings.phantom_offset_m:g}", "--wait", f"{wait_s:g}",
            "--seed", str(settings.seed), "--out", str(out)]
    if zenoh_config:
        argv += ["--zenoh-config", zenoh_config]
    return argv


def load_attack(path: Path) -> dict[str, Any] | None:
    """attack.json, or None if the attacker wrote none (or garbage)."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def rejections(state: FieldState) -> dict[str, Any]:
    """What the agents refused, by kind: the secure bus's rejected_<reason>, the neighbour table's
    refusals, the command endpoint's; totals and per sysid (from each agent's stats at exit)."""
    per: dict[str, dict[str, int]] = {}
    for t in state.tracks.values():
        s = t.stats
        mine: dict[str, int] = {}
        for k, v in (s.get("bus") or {}).items():
            if k.startswith("rejected_") and isinstance(v, int) and v:
                mine[f"signature: {k[len('rejected_'):]}"] = v
            elif k in ("rx_dropped", "dropped_backlog", "truncated") and isinstance(v, int) and v:
                mine[f"transport: {k}"] = v
        for k, v in (s.get("neighbours") or {}).items():
            if k != "accepted" and isinstance(v, int) and v:
                mine[f"neighbour table: {k}"] = v
        for k, v in (s.get("operator") or {}).items():
            if (k.startswith("cmd_") or k in ("refused_unauthenticated", "not_for_us", "superseded")) \
                    and isinstance(v, int) and v:
                mine[f"commands: {k}"] = v
        if s:
            per[str(t.sysid)] = mine
    total: dict[str, int] = {}
    for mine in per.values():
        for k, v in mine.items():
            total[k] = total.get(k, 0) + v
    return {"total": dict(sorted(total.items(), key=lambda kv: -kv[1])), "by_sysid": per,
            "agents_reporting": len(per)}


def _check(ok: bool, value: Any, threshold: Any, detail: str) -> dict[str, Any]:
    return {"ok": bool(ok), "value": value, "threshold": threshold, "detail": detail}


def _truth_at(truth: Truth, sysid: int, t_unix: float) -> tuple[float, float] | None:
    times, pts = truth.track(sysid)
    if len(times) == 0 or not times[0] <= t_unix <= times[-1]:
        return None
    return float(np.interp(t_unix, times, pts[:, 0])), float(np.interp(t_unix, times, pts[:, 1]))


def judge(settings: AttackSettings, attack: dict[str, Any] | None, state: FieldState, truth: Truth | None,
          record_dirs: dict[int, Path], dt_s: float, tls: bool = False) -> tuple[dict[str, dict[str, Any]],
                                                                                 dict[str, Any]]:
    """(the four attack checks, the attack's figures for summary.json); see the module docstring.
    `tls`: the swarm was on TLS + mTLS + ACL: the attacker must not have heard it at all."""
    real = set(state.sysids)
    steps = {i: read_steps(d / f"sysid-{i}.jsonl")[1] for i, d in record_dirs.items()}
    times = {i: [float(e.get("unix_s", math.nan)) for e in es] for i, es in steps.items()}
    figures: dict[str, Any] = {"rejections": rejections(state)}
    checks: dict[str, dict[str, Any]] = {}
    # -- attacked: it happened, and during the flight
    all_t = [t for ts in times.values() for t in ts if math.isfinite(t)]
    if attack is None:
        checks["attacked"] = _check(False, None, "attack.json", "the attacker wrote no attack.json")
    else:
        start, end = float(attack.get("start_unix_s", math.inf)), float(attack.get("end_unix_s", -math.inf))
        go = [float(c["sent_unix_s"]) for c in state.commands if c["kind"] == "go"]
        if all_t:
            covered = sum(1 for t in all_t if start <= t <= end) / len(all_t)
        else:  # no step flown (the attack may be why): it covered the flight if it covered the go
            covered = 1.0 if go and start <= go[0] <= end else 0.0
        heard = set(attack.get("real_sysids_heard", []))
        sent = int(attack.get("total", 0))
        figures.update({"sent": attack.get("sent", {}), "sent_total": sent,
                        "phantom_sysids": attack.get("phantom_sysids", []),
                        "impersonated_sysids": attack.get("impersonated_sysids", []),
                        "flood_rate_achieved_per_s": attack.get("flood_rate_achieved_per_s"),
                        "window_unix_s": [start, end], "steps_covered_fraction": round(covered, 4),
                        "heard_sysids": sorted(heard)})
        ok = sent > 0 and covered >= settings.covered_fraction_min and (not heard if tls else real <= heard)
        if tls:
            checks["attacked"] = _check(ok, sorted(heard), [], (
                f"the transport kept it out: {sent} messages sent blind over {end - start:.1f} s, it heard none "
                "of the swarm (TLS + mTLS + ACL)") if not heard else
                f"it heard sysid {sorted(heard)} through TLS + mTLS + ACL")
        else:
            checks["attacked"] = _check(ok, round(covered, 3), settings.covered_fraction_min,
                                        f"{sent} messages sent over {end - start:.1f} s (flood "
                                        f"{attack.get('flood_rate_achieved_per_s')}/s), heard sysid "
                                        f"{sorted(heard) or 'none'} of {sorted(real)}, window covered "
                                        + (f"{100 * covered:.0f}% of the steps" if all_t else
                                           ("the go (no step was flown)" if covered else "neither a step nor the go")))
    return _finish(settings, checks, figures, state, steps, times, real, truth, dt_s)


def _finish(settings: AttackSettings, checks: dict[str, dict[str, Any]], figures: dict[str, Any], state: FieldState,
            steps: dict[int, list[dict[str, Any]]], times: dict[int, list[float]], real: set[int],
            truth: Truth | None, dt_s: float) -> tuple[dict[str, dict[str, Any]], dict[str, Any]]:
    """The checks of the flight records and the commands."""
    # -- attack_states / attack_neighbours: every neighbour offered in every step
    foreign_used = foreign_offered = impostor = moved = replayed = 0
    foreign_ids: set[int] = set()
    pairs = heard_pairs = 0
    deaf: dict[int, int] = {}
    for i, entries in steps.items():
        last_seq: dict[int, int] = {}
        for e in entries:
            t = float(e.get("unix_s", math.nan))
            genuine: set[int] = set()
            for n in e.get("neighbours") or []:
                sid, seq = int(n.get("sysid", -1)), int(n.get("seq", -1))
                if sid not in real or sid == i:
                    foreign_offered += 1
                    foreign_used += bool(n.get("used"))
                    foreign_ids.add(sid)
                    continue
                bad = False
                if seq >= IMPERSONATION_SEQ:
                    impostor += 1
                    bad = True
                if seq < last_seq.get(sid, -1):
                    replayed += 1
                    bad = True
                last_seq[sid] = max(seq, last_seq.get(sid, -1))
                where = _truth_at(truth, sid, t - float(n.get("age_s", 0.0))) if truth is not None else None
                if where is not None and math.hypot(float(n["north_m"]) - where[0],
                                                    float(n["east_m"]) - where[1]) > settings.neighbour_tolerance_m:
                    moved += 1
                    bad = True
                if not bad:
                    genuine.add(sid)
            for j, tj in times.items():  # every other vehicle stepping at the time must be there
                if j == i or not any(abs(x - t) <= dt_s for x in tj):
                    continue
                pairs += 1
                if j in genuine:
                    heard_pairs += 1
                else:
                    deaf[i] = deaf.get(i, 0) + 1
    bad_states = foreign_offered + impostor + moved + replayed
    parts = []
    if foreign_offered:
        parts.append(f"states of sysid(s) outside the swarm ({', '.join(map(str, sorted(foreign_ids)[:8]))}) offered "
                     f"{foreign_offered} times, USED in {foreign_used} neighbour slots")
    if impostor:
        parts.append(f"{impostor} impersonated states (seq >= 2^61) offered")
    if moved:
        parts.append(f"{moved} neighbour states more than {settings.neighbour_tolerance_m:g} m off the ground truth")
    if replayed:
        parts.append(f"{replayed} neighbour states older than one already used (replays)")
    n_steps = sum(len(es) for es in steps.values())
    none = "no step was flown: nothing to judge"
    checks["attack_states"] = _check(bad_states == 0 and n_steps > 0, bad_states, 0,
                                     "; ".join(parts) if parts else
                                     f"{n_steps} steps: every neighbour a real sysid with its genuine state"
                                     if n_steps else none)
    frac = heard_pairs / pairs if pairs else 0.0
    checks["attack_neighbours"] = _check(pairs > 0 and frac >= settings.heard_fraction_min, round(frac, 4),
                                         settings.heard_fraction_min,
                                         f"{heard_pairs} of {pairs} (step, neighbour stepping then) pairs had that "
                                         f"neighbour's genuine state" + (
                                             f"; missing most at sysid {max(deaf, key=deaf.get)}" if deaf else "")
                                         if pairs else none)
    figures["neighbour_states"] = {"foreign_offered": foreign_offered, "foreign_used": foreign_used,
                                   "impersonated": impostor, "off_truth": moved, "replayed": replayed,
                                   "heard_fraction": round(frac, 4)}
    checks["attack_commands"], figures["commands"] = _commands(state)
    return checks, figures


def _commands(state: FieldState) -> tuple[dict[str, Any], dict[str, Any]]:
    """No forged command obeyed (see the module docstring)."""
    genuine = {int(c["cmd_id"]) for c in state.commands if c.get("cmd_id") is not None}
    forged_acks = [a for a in state.acks_heard if int(a["cmd_id"]) not in genuine]
    sent: dict[str, list[float]] = {}
    for c in state.commands:
        sent.setdefault(c["kind"], []).append(float(c["sent_unix_s"]))
    extra: dict[int, list[str]] = {}
    early: list[str] = []
    for t in state.tracks.values():
        counts: dict[str, int] = {}
        for ev in t.operator:
            counts[ev["kind"]] = counts.get(ev["kind"], 0) + 1
        for kind, n in counts.items():
            if n > len(sent.get(kind, [])):
                extra.setdefault(t.sysid, []).append(f"{n - len(sent.get(kind, []))} {kind}")
        go = min(sent.get("go", [math.inf]))
        took = t.phase_times.get("taking_control", t.phase_times.get("takeoff"))
        if took is not None and took < go - 0.2:
            early.append(f"{t.sysid} took off {go - took:.1f} s before the go" if math.isfinite(go)
                         else f"{t.sysid} took off with no go sent")
        land = min(sent.get("land", [math.inf]))
        ended = min((t.phase_times[p] for p in ("ending", "landing") if p in t.phase_times), default=None)
        if ended is not None and ended < land - 0.2 and not t.failsafes:
            early.append(f"{t.sysid} landed {'before the land' if math.isfinite(land) else 'with no land sent'}")
    parts = []
    if forged_acks:
        who = sorted({int(a["sysid"]) for a in forged_acks})
        kinds = sorted({str(a["kind"]) for a in forged_acks})
        parts.append(f"{len(forged_acks)} acks to forged commands ({', '.join(kinds)}) from sysid "
                     f"{', '.join(map(str, who))}")
    if extra:
        parts.append("commands handled beyond the genuine ones: " + "; ".join(
            f"sysid {s}: {', '.join(v)}" for s, v in sorted(extra.items())))
    if early:
        parts.append("; ".join(early))
    ok = not parts and bool(genuine)
    detail = "; ".join(parts) if parts else (f"{len(genuine)} genuine commands; no ack to any other, no command "
                                             "handled beyond them, no take-off or landing before its command")
    figures = {"genuine": len(genuine), "acks_to_forged": len(forged_acks),
               "handled_beyond_genuine": {str(k): v for k, v in extra.items()}, "early_phase_changes": early}
    return _check(ok, len(forged_acks) + sum(len(v) for v in extra.values()) + len(early), 0, detail), figures
