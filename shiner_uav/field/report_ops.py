"""The report's sections on the operator's commands, the run's security and the attack (report.md)."""

from __future__ import annotations

import statistics
from typing import Any

PER_VEHICLE_MAX = 12
"""Answers listed vehicle by vehicle up to this many vehicles (beyond: the refusals and silences only)."""


def commands_md(s: dict[str, Any]) -> list[str]:
    """## Operator commands: each command's send time, sends, and every vehicle's answer."""
    if s.get("operator") != "operator":
        return ["", "## Operator commands", "", "None: the agents took off on their own (`--go now`) and ended "
                "after `--steps` (a run without an operator)."]
    cmds = s.get("commands") or []
    lines = ["", "## Operator commands", "",
             "Sent by the orchestrator as a ground station (the code of `shiner-uav swarm`), each resent until every "
             "running vehicle answered; times in seconds after the start of the run, answer delays after the first "
             "send.", "",
             "| t (s) | command | why | sends | accepted | refused | no answer | answer delay p50 / max (s) |",
             "|---|---|---|---|---|---|---|---|"]
    if not cmds:
        lines.append("| - | - | no command was sent | - | - | - | - | - |")
    for c in cmds:
        delays = [a["after_s"] for a in c.get("acks", {}).values()]
        d = f"{statistics.median(delays):.3f} / {max(delays):.3f}" if delays else "-"
        silent = ", ".join(map(str, c.get("silent_running", []))) or "-"
        if c.get("gone"):
            silent += f" (ended: {', '.join(map(str, c['gone']))})"
        lines.append(f"| {c['sent_s']:.1f} | {c['kind']} | {c['reason']} | {c.get('sends', 0)} | "
                     f"{len(c.get('accepted', []))}/{len(c.get('expected', []))} | "
                     f"{', '.join(map(str, c.get('refused', []))) or '-'} | {silent} | {d} |")
    if cmds and s.get("vehicles", 0) <= PER_VEHICLE_MAX:
        lines += ["", "| command | sysid | answer | after (s) | phase | detail |", "|---|---|---|---|---|---|"]
        for c in cmds:
            for sysid in c.get("expected", []):
                a = c.get("acks", {}).get(str(sysid))
                if a is None:
                    lines.append(f"| {c['kind']} | {sysid} | **none** | - | - | - |")
                else:
                    lines.append(f"| {c['kind']} | {sysid} | {'accepted' if a['accepted'] else '**REFUSED**'} | "
                                 f"{a['after_s']:.3f} | {a['phase']} | {str(a['detail']).replace('|', '/')} |")
    else:
        for c in cmds:
            for sysid in c.get("refused", []):
                a = c["acks"][str(sysid)]
                lines.append(f"- {c['kind']}: sysid {sysid} REFUSED in {a['phase']}: {a['detail']}")
    return lines


def security_md(s: dict[str, Any]) -> list[str]:
    """## Security: what was signed, and the MAVLink provisioning."""
    sec = s.get("security") or {}
    if not sec.get("secure"):
        return ["", "## Security", "", "None (`--secure` not given): bus messages and commands unsigned (`--insecure`), "
                "MAVLink unsigned. Any host on the network could steer this swarm."]
    lines = ["", "## Security", "",
             f"- Zenoh: every state, status, command and ack signed (Ed25519) and verified against the roster; "
             f"transport: {sec.get('zenoh')}",
             f"- Keyring of the run: `{sec.get('keyring')}`; each agent ran with only its own bundle "
             f"(`{sec.get('bundles')}/drone-N`), the ground station with the operator's (`ground`)",
             "- MAVLink 2 signing: each vehicle's key sent with SETUP_SIGNING before its agent started; the agent "
             "(`--signing-key`) and the field's GCS link sign, the autopilot refuses unsigned packets"]
    prov = sec.get("mavlink_signing") or {}
    bad = {k: v for k, v in prov.items() if not v.startswith("confirmed")}
    lines.append(f"- Provisioning: {len(prov) - len(bad)} of {len(prov)} vehicles confirmed signing"
                 + ("; " + "; ".join(f"sysid {k}: {v}" for k, v in bad.items()) if bad else ""))
    return lines


def attack_md(s: dict[str, Any]) -> list[str]:
    """## Attack: what the hostile process sent, and what it achieved (nothing, with --secure)."""
    a = s.get("attack")
    if a is None:
        return []
    secure = bool(a.get("secure"))
    checks = {k: v for k, v in (s.get("verdict") or {}).items() if k.startswith("attack")}
    failed = [k for k, v in checks.items() if not v["ok"]]
    if secure and not failed:
        head = ("The swarm flew as if the attacker were not there: no attacker state was used in any step, no forged "
                "command was obeyed, every real neighbour was still heard.")
    elif secure:
        head = "**Signatures on, and the attacker still achieved something:** " + "; ".join(
            checks[k]["detail"] for k in failed)
    else:
        head = ("**Signatures off (no `--secure`): this run shows the damage an attacker on the network does.** "
                + ("; ".join(f"{k}: {checks[k]['detail']}" for k in failed) if failed else
                   "It achieved nothing this time (the checks passed)."))
    if "TLS" in str((s.get("security") or {}).get("zenoh", "")):
        where = ("The swarm ran on the TLS + mTLS + ACL profiles (`--tls`, `shiner-uav keys zenoh-config`): the "
                 "attacker, with no certificate from the swarm's CA, could not open a session with any of it "
                 f"(it heard sysid {a.get('heard_sysids') or 'none'}) and attacked blind.")
    else:
        where = ("The attacker ran on the plain (non-TLS) Zenoh transport so that its messages reach the signature "
                 "layer; on the TLS + mTLS + ACL profiles (`--tls`, `shiner-uav keys zenoh-config`) a host without a "
                 "swarm certificate cannot open a session at all (tests/keys/test_zenoh_tls_acl.py).")
    lines = ["", "## Attack", "", head, "", where, ""]
    sent = a.get("sent") or {}
    if sent:
        lines += [f"Sent {a.get('sent_total', 0)} messages; flood {a.get('flood_rate_achieved_per_s')} messages/s "
                  f"achieved; phantom sysids {a.get('phantom_sysids')}, impersonated {a.get('impersonated_sysids')}.",
                  "", "| sent | count |", "|---|---|"]
        lines += [f"| {k} | {v} |" for k, v in sorted(sent.items(), key=lambda kv: -kv[1])]
    rej = (a.get("rejections") or {}).get("total") or {}
    lines += ["", f"Refused by the agents, by kind (their counters at exit, {(a.get('rejections') or {}).get('agents_reporting', 0)} "
              "agents):", "", "| refused | count |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in rej.items()] or ["| - | 0 |"]
    ns = a.get("neighbour_states") or {}
    cmd = a.get("commands") or {}
    lines += ["", f"- Neighbour states in the flight records: {ns.get('foreign_offered', 0)} from outside the swarm "
                  f"({ns.get('foreign_used', 0)} used), {ns.get('impersonated', 0)} impersonated, "
                  f"{ns.get('off_truth', 0)} off the ground truth, {ns.get('replayed', 0)} replayed; "
                  f"genuine neighbours heard in {100 * float(ns.get('heard_fraction', 0.0)):.1f}% of the step pairs",
              f"- Commands: {cmd.get('genuine', 0)} genuine; {cmd.get('acks_to_forged', 0)} acks to forged commands; "
              f"handled beyond the genuine: {cmd.get('handled_beyond_genuine') or 'none'}; early take-offs or "
              f"landings: {', '.join(cmd.get('early_phase_changes') or []) or 'none'}"]
    return lines
