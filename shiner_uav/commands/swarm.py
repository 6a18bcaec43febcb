"""`shiner-uav swarm`: the operator's ground station over Zenoh: status, go, hold, resume, land, rtl."""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import signal
import sys
import time
from typing import Any

from shiner_uav.config import ConfigError, UsageError

ACTIONS = ("status", "go", "hold", "resume", "land", "rtl")
EPILOG = """\
commands are signed with the operator key (--keyring: the operator's keyring, or its ground
bundle from keys export --operator) and resent until every expected vehicle answered or
--timeout passed. Expected vehicles: --sysids (the command is then addressed to them only),
else the roster's active drones, else every vehicle whose status is heard within --listen s. Each answer is printed: accepted or REFUSED with
the vehicle's reason, and its phase; silent vehicles are named.
  go [--reference LAT,LON,ALT]  take off (the reference point, ALT metres AMSL at the ground, sets
                                the swarm frame of vehicles configured without one)
  hold / resume                 stop where they are (zero velocity) / carry on
  land / rtl                    end the flight on every vehicle, whatever their neighbours do
  status [--once]               a live table (sysid, phase, position, altitude, battery, GPS,
                                neighbours, last heard, failsafes, clock offset); Ctrl-C ends it
exit status: 0 every expected vehicle accepted (status: every expected vehicle heard), 1 one
refused or stayed silent (status: one not heard), 2 bad flag, keyring or Zenoh config.
"""


def register(subparsers: Any) -> None:
    from shiner_uav.commands.bus_security import add_bus_flags

    common = argparse.ArgumentParser(add_help=False)
    add_bus_flags(common, "the operator's keyring (shiner-uav keys init) or a ground bundle (keys export "
                          "--operator): commands are signed with the operator key, answers verified")
    common.add_argument("--zenoh-config", default=None, metavar="PATH",
                        help="Zenoh JSON5 config or profile name (default: configs/zenoh/peer.json5)")
    common.add_argument("--sysids", default=None, metavar="LIST",
                        help="the vehicles, e.g. 1-5 or 1,4,7-9 (commands are then addressed to them only)")
    common.add_argument("--timeout", type=float, default=5.0, metavar="S",
                        help="seconds to wait for every expected answer (status --once: to hear everyone)")
    common.add_argument("--listen", type=float, default=2.0, metavar="S",
                        help="without --sysids or a roster: seconds to listen for statuses first (default 2)")
    common.add_argument("--json", action="store_true", help="JSON on stdout")
    p = subparsers.add_parser("swarm", help="the operator's ground station: swarm status and commands",
                              description=__doc__, epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="action", metavar="ACTION", parser_class=type(p))
    sub.required = True
    for action in ACTIONS:
        q = sub.add_parser(action, parents=[common], help=_HELP[action])
        if action == "go":
            q.add_argument("--reference", default=None, metavar="LAT,LON,ALT",
                           help="swarm reference point (degrees, degrees, metres AMSL at the ground)")
        if action == "status":
            q.add_argument("--once", action="store_true", help="print the table once and exit")
            q.add_argument("--hz", type=float, default=2.0, help="live refresh rate (default 2 Hz)")
        q.set_defaults(run=run)


_HELP = {"status": "live table of every vehicle (or --once)", "go": "take off (optionally with a reference point)",
         "hold": "stop every vehicle where it is", "resume": "end the hold", "land": "land every vehicle",
         "rtl": "return every vehicle to launch"}


def _positive(name: str, value: float) -> float:
    if not (math.isfinite(value) and value > 0):
        raise UsageError(f"{name} must be > 0 seconds, got {value}")
    return value


def _parse(args: argparse.Namespace) -> None:
    from shiner_uav.keys.roster import parse_sysids

    _positive("--timeout", args.timeout)
    if not (math.isfinite(args.listen) and args.listen >= 0):
        raise UsageError(f"--listen must be >= 0 seconds, got {args.listen}")
    try:
        args.sysid_list = parse_sysids(args.sysids) if args.sysids is not None else None
    except ValueError as exc:
        raise UsageError(f"--sysids: {exc}") from None
    args.reference_point = None
    if getattr(args, "reference", None) is not None:
        parts = args.reference.split(",")
        try:
            if len(parts) != 3:
                raise ValueError("expected LAT,LON,ALT (ALT metres AMSL at the ground)")
            from shiner_uav.core.geodesy import GeoPoint

            lat, lon, alt = (float(x) for x in parts)
            ref = GeoPoint(lat_deg=lat, lon_deg=lon, alt_m=alt)
            if not -500.0 <= alt <= 10_000.0:
                raise ValueError(f"ALT {alt:g} m AMSL is not an altitude on Earth (-500..10000)")
        except ValueError as exc:
            raise UsageError(f"--reference {args.reference}: {exc}") from None
        args.reference_point = (ref.lat_deg, ref.lon_deg, ref.alt_m)
    if args.action == "status":
        _positive("--hz", args.hz)
    if args.zenoh_config is not None:
        from shiner_uav.bus.base import BusError
        from shiner_uav.bus.zenoh_bus import resolve_zenoh_config

        try:
            resolve_zenoh_config(args.zenoh_config)
        except BusError as exc:
            raise UsageError(f"--zenoh-config: {exc}") from None


def run(args: argparse.Namespace) -> int:
    from shiner_uav.commands.bus_security import resolve_bus
    from shiner_uav.ground.session import operator_security

    _parse(args)
    choice = resolve_bus(args, "operator", security_of=operator_security)  # insecure: the bus warns loudly
    return asyncio.run(_main(args, choice))


async def _main(args: argparse.Namespace, choice: Any) -> int:
    from shiner_uav.bus.base import BusError
    from shiner_uav.ground.session import open_station

    try:
        station = open_station("zenoh", choice.swarm, choice.security, config_path=args.zenoh_config)
    except BusError as exc:
        raise ConfigError(f"zenoh: {exc}") from None
    try:
        roster = choice.security.roster if choice.secure else None
        if args.action == "status":
            return await _status(args, choice.swarm, station, roster)
        return await _command(args, station, roster)
    finally:
        station.bus.close()


async def _expected(args: argparse.Namespace, station: Any, roster: Any) -> tuple[list[int], str]:
    from shiner_uav.ground.commands import expected_sysids

    if not args.sysid_list and roster is None and args.listen > 0:
        await asyncio.sleep(args.listen)  # statuses come at 1 Hz
    return expected_sysids(args.sysid_list, roster, station.statuses)


async def _command(args: argparse.Namespace, station: Any, roster: Any) -> int:
    from shiner_uav.ground.commands import EXIT_NOT_ALL, send_command

    expected, source = await _expected(args, station, roster)
    if not expected:
        print("shiner-uav swarm: no vehicle to command: none in --sysids or the roster, and no status heard "
              f"within {args.listen:g} s (give --sysids)", file=sys.stderr)
        return EXIT_NOT_ALL
    try:
        outcome = await send_command(station, args.action, expected, source, targets=args.sysid_list,
                                     reference=args.reference_point, timeout_s=args.timeout)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if args.json:
        print(json.dumps(outcome.to_json()))
    else:
        print("\n".join(outcome.lines()))
    return outcome.exit_status


async def _status(args: argparse.Namespace, swarm: str, station: Any, roster: Any) -> int:
    from shiner_uav.ground import table as tbl
    from shiner_uav.ground.commands import expected_sysids

    expected = args.sysid_list or (expected_sysids(None, roster, [])[0] if roster is not None else [])

    def snapshot() -> list:
        return tbl.rows(station.statuses, time.monotonic(), expected, station.clock_offsets())

    if args.once:
        end = time.monotonic() + args.timeout
        while time.monotonic() < end:
            heard = set(station.statuses)
            if expected and set(expected) <= heard:
                break
            await asyncio.sleep(0.1)
        rows = snapshot()
        _print_table(args, swarm, rows)
        return 0 if rows and not tbl.missing(rows) and any(r.state == "ok" for r in rows) else 1
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    period = 1.0 / args.hz
    if args.json:
        while not stop.is_set():
            print(json.dumps(tbl.to_json(snapshot(), swarm, time.time())), flush=True)
            await _wait(stop, max(period, 1.0))
        return 0
    from rich.console import Console
    from rich.live import Live

    with Live(tbl.render(snapshot(), _title(swarm, snapshot())), console=Console(), auto_refresh=False) as live:
        while not stop.is_set():
            rows = snapshot()
            live.update(tbl.render(rows, _title(swarm, rows)), refresh=True)
            await _wait(stop, period)
    return 0


def _title(swarm: str, rows: list) -> str:
    from shiner_uav.ground.table import summary

    return f"swarm {swarm} at {time.strftime('%H:%M:%S')}: {summary(rows)}"


async def _wait(event: asyncio.Event, seconds: float) -> None:
    try:
        await asyncio.wait_for(event.wait(), seconds)
    except asyncio.TimeoutError:
        pass


def _print_table(args: argparse.Namespace, swarm: str, rows: list) -> None:
    from shiner_uav.ground import table as tbl

    if args.json:
        print(json.dumps(tbl.to_json(rows, swarm, time.time())))
        return
    from rich.console import Console

    Console(width=max(120, Console().width)).print(tbl.render(rows, _title(swarm, rows)))
