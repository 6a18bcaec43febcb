"""`shiner-uav preflight`: the bench check of one vehicle before its first flight (PASS / WARN / FAIL)."""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import time
from typing import Any

from shiner_uav.config import ConfigError, UsageError, config_dir

EPILOG = """\
checks, in order: heartbeat, sysid (SYSID_THISMAV / MAV_SYS_ID), armed, setpoint_timeout
(GUID_TIMEOUT 1-3 s; PX4 COM_OF_LOSS_T and COM_OBL_RC_ACT), fence (the autopilot's own, above the
highest layer), battery_failsafe, streams (at the rates the agent asks for), sensor (arrives,
is a number, changes), gps (fix, satellites, HDOP), ekf (flags), prearm, reference (distance from
the reference point, inside the fence), ceiling, clock (the companion against the autopilot's
GPS time), bus_security, neighbours and duplicate_sysid (on the swarm bus, with --keyring or
--insecure), mavlink_signing. FAIL: the flight would be unsafe or would not start. WARN: flyable,
a second line of defence is missing or something could not be checked. It sends nothing that
changes the vehicle (no mode, arm or parameter).
exit status: 0 no FAIL (WARNs allowed), 1 at least one FAIL, 2 bad flag or config.
"""


def register(subparsers: Any) -> None:
    from shiner_uav.commands.bus_security import add_bus_flags

    p = subparsers.add_parser("preflight", help="bench check of one vehicle before its first flight",
                              description=__doc__, epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sysid", type=int, required=True, help="the vehicle's MAVLink system id (1-255)")
    p.add_argument("--connect", required=True, help="MAVLink connection, as for the agent (udpout:..., /dev/ttyX,BAUD)")
    p.add_argument("--config", default=None, help="agent TOML the vehicle will fly with (default: configs/agent.toml)")
    p.add_argument("--reference", default=None, metavar="LAT,LON,ALT",
                   help="the reference point the go will carry (default: the config's [reference])")
    add_bus_flags(p, "this drone's keyring bundle: its keys are checked and the bus is listened to, verified")
    p.add_argument("--zenoh-config", default=None, metavar="PATH", help="Zenoh JSON5 config or profile name")
    p.add_argument("--signing-key", default=None, metavar="FILE",
                   help="MAVLink 2 signing key file (overrides [link] signing_key), as for the agent")
    p.add_argument("--wait", type=float, default=60.0, metavar="S",
                   help="seconds to wait for a position (a cold boot takes ~40 s; default 60)")
    p.add_argument("--measure", type=float, default=5.0, metavar="S", help="seconds of measuring (default 5)")
    p.add_argument("--clock-tolerance-s", type=float, default=1.0, metavar="S",
                   help="largest acceptable companion clock offset against GPS time (default 1 s)")
    p.add_argument("--json", action="store_true", help="the checklist as one JSON object")
    p.add_argument("--fault-clock-offset-s", type=float, default=0.0, help=argparse.SUPPRESS)
    p.set_defaults(run=run)


def _check_args(args: argparse.Namespace) -> None:
    if not 1 <= args.sysid <= 255:
        raise UsageError(f"--sysid must be 1-255, got {args.sysid}")
    for name in ("wait", "measure", "clock_tolerance_s"):
        value = getattr(args, name)
        if not (math.isfinite(value) and value > 0):
            raise UsageError(f"--{name.replace('_', '-')} must be > 0, got {value}")
    if not math.isfinite(args.fault_clock_offset_s):
        raise UsageError(f"--fault-clock-offset-s must be finite, got {args.fault_clock_offset_s}")
    from shiner_uav.link.base import LinkError
    from shiner_uav.link.connstr import parse_connection

    try:
        parse_connection(args.connect)
    except LinkError as exc:
        raise UsageError(f"--connect: {exc}") from None


def _reference(args: argparse.Namespace, cfg: Any) -> Any:
    if args.reference is None:
        return cfg.reference
    from shiner_uav.core.geodesy import parse_geopoint

    if len(args.reference.split(",")) != 3:
        raise UsageError(f"--reference {args.reference}: expected LAT,LON,ALT (ALT metres AMSL at the ground)")
    try:
        return parse_geopoint(args.reference)
    except ValueError as exc:
        raise UsageError(f"--reference: {exc}") from None


def _signing(args: argparse.Namespace, cfg: Any) -> tuple[bytes | None, str]:
    path, source = (args.signing_key, "--signing-key") if args.signing_key else (cfg.link.signing_key, "[link] signing_key")
    if not path:
        return None, ""
    from shiner_uav.link.base import LinkError
    from shiner_uav.link.pymavlink_link import load_signing_key

    try:
        return load_signing_key(path), f"{source} {path}"
    except OSError as exc:
        raise UsageError(f"{source} {path}: cannot read: {exc.strerror or exc}") from None
    except LinkError as exc:
        raise UsageError(f"{source}: {exc}") from None


def _bus(args: argparse.Namespace) -> tuple[Any, Any, bool]:
    """(BusFacts or None, the security to listen with or None, whether the keyring has a MAVLink key)."""
    from shiner_uav.commands.bus_security import swarm_name
    from shiner_uav.ground.checklist import BusFacts
    from shiner_uav.keys.keyring import Keyring, KeyringError

    if args.keyring is None and not args.insecure:
        if args.swarm is not None:
            raise UsageError("--swarm: give --keyring DIR (this drone's bundle) or --insecure to check the bus")
        return None, None, False
    if args.insecure:
        swarm = swarm_name(args)
        return BusFacts(swarm, False, f"INSECURE bus (--insecure): messages on shiner/{swarm}/** are neither signed "
                        "nor verified; any host on the network can steer this swarm"), None, False
    try:
        ring = Keyring.open(args.keyring)
    except KeyringError as exc:
        return BusFacts(args.swarm or "?", True, "", keyring_problem=str(exc)), None, False
    swarm = swarm_name(args, ring)
    has_mav = ring.secret_path(f"mavlink-{args.sysid}.key").exists()
    from shiner_uav.ground.session import listener_security

    listen = listener_security(ring)
    problem = ""
    try:
        security = ring.bus_security(args.sysid)
        roster = security.roster
        if roster.operator is None or roster.operator.revoked:
            problem = f"{ring.path}: the roster has no (active) operator key: this drone would obey no swarm command"
        entry = roster.drones.get(args.sysid)
        if entry is not None and entry.revoked:
            problem = f"{ring.path}: sysid {args.sysid} is revoked in the roster"
    except KeyringError as exc:
        problem = str(exc)
    drones = sum(1 for e in listen.roster.drones.values() if not e.revoked)
    return BusFacts(swarm, True, f"signed: drone-{args.sysid}'s key in {ring.path} matches the roster of swarm {swarm} "
                    f"({drones} drones + operator)", keyring_problem=problem,
                    keyring_warning=_stamp_warning(ring.path)), listen, has_mav


def _stamp_warning(path: Any) -> str:
    """Why the signing stamps could not be persisted in the keyring's state/ ("" if they can)."""
    import os
    from pathlib import Path

    state = Path(path) / "state"
    where = state if state.exists() else Path(path)
    if os.access(where, os.W_OK):
        return ""
    return (f"{where} is not writable by this user: the signing stamp floor cannot be saved, and after a reboot "
            "with its clock behind, this drone's messages would be refused as replays (make state/ writable)")


def run(args: argparse.Namespace) -> int:
    from shiner_uav.agent.config import load_agent_config

    _check_args(args)
    cfg = load_agent_config(args.config or (config_dir() / "agent.toml"))
    reference = _reference(args, cfg)
    key, source = _signing(args, cfg)
    bus, listen, has_mav = _bus(args)
    return asyncio.run(_main(args, cfg, reference, key, source, bus, listen, has_mav))


async def _main(args, cfg, reference, key, source, bus, listen, has_mav) -> int:
    import logging

    from shiner_uav.bus.base import BusError
    from shiner_uav.ground.checklist import exit_status, json_report, run_checks, text_report
    from shiner_uav.ground.preflight_gather import gather
    from shiner_uav.ground.session import open_station

    logging.getLogger("shiner_uav").setLevel(logging.ERROR)  # the checklist says it all
    station = None
    if bus is not None and (listen is not None or not bus.secure):  # not when the keyring cannot be opened
        try:
            station = open_station("zenoh", bus.swarm, listen, config_path=args.zenoh_config)
        except BusError as exc:
            raise ConfigError(f"zenoh: {exc}") from None
    offset = args.fault_clock_offset_s
    try:
        facts = await gather(args.sysid, args.connect, cfg, reference=reference, signing_key=key,
                             signing_source=source, keyring_has_mavlink_key=has_mav, bus=bus if station else None,
                             station=station, wait_s=args.wait, measure_s=args.measure,
                             unix_time=(lambda: time.time() + offset) if offset else time.time,
                             clock_tolerance_s=args.clock_tolerance_s)
    finally:
        if station is not None:
            station.bus.close()
    if bus is not None and station is None:
        facts.bus = bus  # a keyring that cannot be opened: its problem is the finding
    checks = run_checks(facts)
    print(json.dumps(json_report(facts, checks)) if args.json else text_report(facts, checks))
    return exit_status(checks)
