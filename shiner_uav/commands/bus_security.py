"""`--keyring DIR | --insecure` and `--swarm`, shared by `agent`, `swarm` and `preflight`.

Decided, as an operator would want: a process that talks on the swarm bus must be told which
it is. With a keyring every message is signed and verified (the drone's own bundle for an
agent, the operator's keyring for the ground station); with `--insecure` (or the agent's
`[bus] insecure = true`) messages are unsigned and anyone on the network can steer the
swarm, which is said loudly at start. With neither, the process refuses to start with a
one-line error naming both: a drone that silently flew unsigned because a flag was forgotten
is the failure this prevents. One exception: `shiner-uav agent --go now` (a bench or test
run that takes off without any operator, e.g. `mock-vehicle --sysid 3` and `shiner-uav agent
--sysid 3 --connect ... --go now`) runs unsigned when no keyring is given, with the same loud
warning; the systemd unit and every operated flight (`--go operator`, the default) need one
of the two. `--swarm` defaults to the keyring's swarm (and must match it), else "shiner".
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from typing import Any

from shiner_uav.config import UsageError

DEFAULT_SWARM = "shiner"


@dataclass(frozen=True)
class BusChoice:
    """The swarm name and the security of one bus endpoint, and a line saying which."""

    swarm: str
    security: Any  # shiner_uav.bus.security.BusSecurity, or None: insecure
    keyring: Any  # shiner_uav.keys.keyring.Keyring, or None
    description: str

    @property
    def secure(self) -> bool:
        return self.security is not None


def add_bus_flags(p: argparse.ArgumentParser, keyring_help: str) -> None:
    """--swarm, and --keyring / --insecure (mutually exclusive)."""
    p.add_argument("--swarm", default=None,
                   help=f"swarm name: keys shiner/<swarm>/... (default: the keyring's swarm, else {DEFAULT_SWARM!r})")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--keyring", default=None, metavar="DIR", help=keyring_help)
    group.add_argument("--insecure", action="store_true",
                       help="unsigned bus messages, nothing verified: anyone on the network can steer the swarm "
                            "(quick local runs only; logged loudly)")


def swarm_name(args: argparse.Namespace, keyring: Any = None) -> str:
    """--swarm (validated), else the keyring's swarm, else the default; UsageError if they differ."""
    from shiner_uav.bus.keyexpr import validate_swarm

    swarm = args.swarm
    if swarm is None:
        swarm = keyring.swarm if keyring is not None else DEFAULT_SWARM
    try:
        validate_swarm(swarm)
    except ValueError as exc:
        raise UsageError(f"--swarm: {exc}") from None
    if keyring is not None and keyring.swarm != swarm:
        raise UsageError(f"--swarm {swarm}: the keyring {keyring.path} is for swarm {keyring.swarm!r}")
    return swarm


def open_keyring(path: str) -> Any:
    """Keyring.open with a one-line UsageError naming the directory."""
    from shiner_uav.keys.keyring import Keyring, KeyringError

    try:
        return Keyring.open(path)
    except KeyringError as exc:
        raise UsageError(f"--keyring: {exc}") from None


def resolve_bus(args: argparse.Namespace, identity: int | str, *, config_insecure: bool = False,
                bench: bool = False, security_of: Any = None) -> BusChoice:
    """The BusChoice for `identity` (a sysid, or "operator"); UsageError naming the problem.
    `bench`: a run without an operator (agent --go now), insecure unless a keyring is given.
    `security_of(keyring)`: how to build the BusSecurity (default `keyring.bus_security(identity)`).

    A drone's keyring must hold that sysid's secret (its own bundle, or the full keyring on a
    bench); the operator's must hold the operator key (the full keyring or a ground bundle)."""
    from shiner_uav.keys.keyring import KeyringError, identity_name

    if args.keyring is None:
        if not (args.insecure or config_insecure or bench):
            raise UsageError("no bus security chosen: give --keyring DIR (signed; see `shiner-uav keys`) or "
                             "--insecure (unsigned, quick local runs only)")
        swarm = swarm_name(args)
        source = ("--insecure" if args.insecure else "[bus] insecure = true" if config_insecure
                  else "--go now without --keyring")
        return BusChoice(swarm, None, None, f"INSECURE bus ({source}): messages on shiner/{swarm}/** are neither "
                         "signed nor verified; any host on the network can steer this swarm")
    ring = open_keyring(args.keyring)
    swarm = swarm_name(args, ring)
    if ring.kind == "drone" and identity != ring.sysid:
        raise UsageError(f"--keyring {ring.path} is the bundle of sysid {ring.sysid}, not of "
                         f"{identity_name(identity)}")
    if ring.kind == "ground" and identity != "operator":
        raise UsageError(f"--keyring {ring.path} is a ground station's bundle: a drone needs its own "
                         "(shiner-uav keys export --sysid N)")
    try:
        security = security_of(ring) if security_of is not None else ring.bus_security(identity)
        roster = security.roster
    except KeyringError as exc:
        raise UsageError(f"--keyring: {exc}") from None
    drones = sum(1 for e in roster.drones.values() if not e.revoked)
    full = " (the full keyring: a drone should carry only its own bundle)" if ring.kind == "swarm" and \
        identity != "operator" else ""
    return BusChoice(swarm, security, ring, f"signed bus as {identity_name(identity)} (keyring {ring.path}, "
                     f"swarm {swarm}, roster of {drones} drones{' + operator' if roster.operator else ''}){full}")
