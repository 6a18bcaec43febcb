"""`mock-vehicle`: run one or many emulated autopilots on one event loop."""

from __future__ import annotations

import argparse
import asyncio
import math
import signal
import sys
from pathlib import Path
from typing import Sequence

from mock_vehicle.autopilot import FLAVOURS
from mock_vehicle.faults import FaultSpec, load_fault_plan
from mock_vehicle.params import ARDUPILOT, PX4, ParamError, ParamStore
from mock_vehicle.server import Server, ServerConfig, load_signing_key, parse_endpoint
from shiner_uav.config import ConfigError, decode, load_toml

PROG = "mock-vehicle"
DEFAULT_ORIGIN = "-35.363261,149.165230,584"
GRID_SPACING_M = 5.0
# Without --field the onboard sensor still reads a field: the paper's cone, darkest 50 m
# from the origin (30 m north, 40 m east), brightness rising 0.2 per metre from there.
DEFAULT_FIELD_CENTRE_NE_M = (30.0, 40.0)
DEFAULT_FIELD_SLOPE = 0.2


class CliError(Exception):
    """A one-line problem with the command line or a file it names."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2
        print(f"{PROG}: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (see the process contract in the team notes)."""
    p = _Parser(prog=PROG, description="MAVLink autopilot emulator (ArduPilot Copter or PX4), one or many vehicles per process.")
    p.add_argument("--sysid", type=int, default=1, help="system id of the first vehicle (1-255)")
    p.add_argument("--count", type=int, default=1, help="number of vehicles; vehicle k gets sysid+k and every port +k")
    p.add_argument("--mavlink", action="append", metavar="CONN", help="udpin:HOST:PORT | udpout:HOST:PORT | tcpin:HOST:PORT (repeatable; default udpin:127.0.0.1:14550)")
    p.add_argument("--autopilot", choices=FLAVOURS, default="ardupilot", help="flavour to emulate")
    p.add_argument("--origin", default=DEFAULT_ORIGIN, metavar="LAT,LON,ALT", help="reference point of the field / NED frame (ground level)")
    p.add_argument("--spawn", metavar="N,E", help="start (and home) of the vehicle, metres from the origin")
    p.add_argument("--layout", metavar="PATH", help="TOML with spawn_ne_m = [[n, e], ...], one row per vehicle")
    p.add_argument("--field", metavar="NAME|PATH|none", help="environment field sensed by the vehicles (shiner_uav core "
                   "field); default: a cone darkest at 30 m N, 40 m E of the origin, 0.2 per m; 'none': no sensor")
    p.add_argument("--sensor-name", default="LIGHT", help="NAMED_VALUE_FLOAT name (<= 10 chars)")
    p.add_argument("--sensor-rate-hz", type=float, default=5.0, help="sensor message rate")
    p.add_argument("--record", metavar="PATH", help="ground-truth CSV")
    p.add_argument("--record-rate-hz", type=float, default=10.0, help="rows per vehicle per second in --record")
    p.add_argument("--events", metavar="PATH", help="autopilot events as JSON lines")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE", help="initial parameter value (repeatable)")
    p.add_argument("--signing-key", metavar="PATH", help="MAVLink 2 signing key (32 raw bytes, 64 hex digits, or a passphrase)")
    p.add_argument("--signing-usb-link", type=int, metavar="N", help="link N (0 = first --mavlink) is a USB port: "
                   "it accepts unsigned packets in signing mode, as ArduPilot's channel 0")
    p.add_argument("--faults", metavar="PATH", help="fault injection TOML (see mock_vehicle/faults.py)")
    p.add_argument("--loss-rx", type=float, help="fault: probability of dropping each received packet")
    p.add_argument("--loss-tx", type=float, help="fault: probability of dropping each sent packet")
    p.add_argument("--latency-s", type=float, help="fault: added one-way delay, s")
    p.add_argument("--die-at-s", type=float, help="fault: every vehicle stops answering at this time, s")
    p.add_argument("--seed", type=int, help="seed of every random process (faults, noise)")
    p.add_argument("--tick-hz", type=float, default=50.0, help="autopilot loop rate")
    p.add_argument("--physics-hz", type=float, default=50.0, help="physics integration rate (>= 50)")
    p.add_argument("--quiet", action="store_true", help="print only the ready line and errors")
    return p


def _pair(text: str, flag: str) -> tuple[float, float]:
    parts = text.split(",")
    try:
        n, e = (float(x) for x in parts)
    except ValueError:
        raise CliError(f"{flag}: expected NORTH_M,EAST_M, got {text!r}") from None
    if not (math.isfinite(n) and math.isfinite(e)):
        raise CliError(f"{flag}: values must be finite, got {text!r}")
    return n, e


def _params(items: Sequence[str], flavour: str) -> dict[str, float]:
    table = PX4 if flavour == "px4" else ARDUPILOT
    store = ParamStore(table, bytewise=False)
    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip().upper()
        if not sep or not name:
            raise CliError(f"--param: expected NAME=VALUE, got {item!r}")
        if name not in table:
            raise CliError(f"--param: unknown {flavour} parameter {name!r}")
        try:
            number = float(value)
        except ValueError:
            raise CliError(f"--param {name}: not a number: {value!r}") from None
        try:
            out[name] = store.check(name, number)
        except ParamError as exc:
            raise CliError(f"--param {exc}") from None
    return out


class Layout:
    """spawn_ne_m rows from a layout TOML."""

    @staticmethod
    def load(path: str, count: int) -> list[tuple[float, float]]:
        import msgspec

        class _Layout(msgspec.Struct, kw_only=True):
            spawn_ne_m: list[tuple[float, float]]

        table, resolved = load_toml(path, "mock")
        if "spawn_ne_m" not in table:
            raise CliError(f"{resolved}: missing key spawn_ne_m")
        layout = decode({"spawn_ne_m": table["spawn_ne_m"]}, _Layout, str(resolved))
        rows = layout.spawn_ne_m
        if len(rows) < count:
            raise CliError(f"{resolved}: spawn_ne_m has {len(rows)} rows, --count needs {count}")
        for i, (n, e) in enumerate(rows):
            if not (math.isfinite(n) and math.isfinite(e)):
                raise CliError(f"{resolved}: spawn_ne_m[{i}] must be finite")
        return [(float(n), float(e)) for n, e in rows[:count]]


def grid_layout(count: int, first: tuple[float, float], spacing_m: float = GRID_SPACING_M) -> list[tuple[float, float]]:
    """Default spawn points: a square grid eastwards and northwards from `first`."""
    side = max(1, math.ceil(math.sqrt(count)))
    return [(first[0] + (k // side) * spacing_m, first[1] + (k % side) * spacing_m) for k in range(count)]


def make_config(args: argparse.Namespace) -> ServerConfig:
    """Validate the arguments into a ServerConfig; CliError/ConfigError on bad input."""
    from shiner_uav.core.geodesy import parse_geopoint

    if not 1 <= args.sysid <= 255:
        raise CliError(f"--sysid must be 1-255, got {args.sysid}")
    if args.count < 1 or args.sysid + args.count - 1 > 255:
        raise CliError(f"--count must be >= 1 and keep sysids <= 255, got {args.count}")
    try:
        endpoints = [parse_endpoint(text) for text in (args.mavlink or ["udpin:127.0.0.1:14550"])]
    except ValueError as exc:
        raise CliError(f"--mavlink: {exc}") from None
    for ep in endpoints:
        if ep.port + args.count - 1 > 65535:
            raise CliError(f"--mavlink {ep}: port + count exceeds 65535")
    try:
        origin = parse_geopoint(args.origin)
    except ValueError as exc:
        raise CliError(f"--origin: {exc}") from None
    if args.spawn and args.layout:
        raise CliError("--spawn and --layout are exclusive")
    if args.layout:
        spawn = Layout.load(args.layout, args.count)
    else:
        first = _pair(args.spawn, "--spawn") if args.spawn else (0.0, 0.0)
        spawn = grid_layout(args.count, first)
    if len(args.sensor_name.encode()) > 10 or not args.sensor_name:
        raise CliError(f"--sensor-name must be 1-10 characters, got {args.sensor_name!r}")
    for flag, value, low in (("--sensor-rate-hz", args.sensor_rate_hz, 0.0), ("--record-rate-hz", args.record_rate_hz, 0.0),
                             ("--tick-hz", args.tick_hz, 1.0), ("--physics-hz", args.physics_hz, 50.0)):
        if not (math.isfinite(value) and value >= low and value > 0):
            raise CliError(f"{flag} must be a number >= {low:g} and > 0, got {value}")
    params = _params(args.param, args.autopilot)
    field_obj = None
    if args.field is None:
        from shiner_uav.core.fields import ConeField

        field_obj = ConeField(centre_ne_m=DEFAULT_FIELD_CENTRE_NE_M, slope=DEFAULT_FIELD_SLOPE)
    elif args.field.lower() != "none":
        from shiner_uav.field_files import load_field

        try:
            field_obj = load_field(args.field)
        except ConfigError:
            raise
        except (OSError, ValueError) as exc:
            raise CliError(f"--field {args.field}: {exc}") from None
    signing_key = None
    if args.signing_key:
        try:
            signing_key = load_signing_key(args.signing_key)
        except OSError as exc:
            raise CliError(f"--signing-key {args.signing_key}: {exc.strerror or exc}") from None
        except ValueError as exc:
            raise CliError(f"--signing-key: {exc}") from None
    try:
        flags = FaultSpec(loss_rx=args.loss_rx, loss_tx=args.loss_tx, latency_s=args.latency_s, die_at_s=args.die_at_s)
    except ValueError as exc:
        raise CliError(f"fault flag: {exc}") from None
    faults = None
    if args.faults or any(v is not None for v in (args.loss_rx, args.loss_tx, args.latency_s, args.die_at_s)):
        faults = load_fault_plan(args.faults, flags, args.seed)
    if args.signing_usb_link is not None and not 0 <= args.signing_usb_link < len(endpoints):
        raise CliError(f"--signing-usb-link must name one of the {len(endpoints)} --mavlink links (0..{len(endpoints) - 1})")
    for path_flag in ("record", "events"):
        value = getattr(args, path_flag)
        if value and not Path(value).resolve().parent.is_dir():
            raise CliError(f"--{path_flag}: directory does not exist: {Path(value).parent}")
    return ServerConfig(
        sysid=args.sysid, count=args.count, flavour=args.autopilot, endpoints=endpoints, origin=origin, spawn_ne_m=spawn,
        params=params, field_obj=field_obj, sensor_name=args.sensor_name, sensor_rate_hz=args.sensor_rate_hz,
        record_path=Path(args.record) if args.record else None, record_rate_hz=args.record_rate_hz,
        events_path=Path(args.events) if args.events else None, signing_key=signing_key,
        signing_usb_link=args.signing_usb_link, faults=faults,
        seed=args.seed if args.seed is not None else 0, tick_hz=args.tick_hz, physics_hz=args.physics_hz,
    )


async def serve(cfg: ServerConfig, quiet: bool = False) -> int:
    """Run until SIGINT/SIGTERM; 0 on a clean stop."""
    server = Server(cfg, log=lambda text: print(f"{PROG}: {text}", file=sys.stderr, flush=True))
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            loop.add_signal_handler(sig, stop.set)
        except (NotImplementedError, RuntimeError):  # pragma: no cover - non-POSIX
            pass
    try:
        await server.start()
        print(f"{PROG}: ready {cfg.count} vehicles", flush=True)
        if not quiet:
            eps = ", ".join(str(ep) for ep in cfg.endpoints)
            print(f"{PROG}: {cfg.flavour} sysid {cfg.sysid}..{cfg.sysid + cfg.count - 1} on {eps} (ports +k per vehicle)",
                  file=sys.stderr, flush=True)
        await server.run(stop)
    finally:
        await server.close()
    if not quiet:
        counters = {k: v for k, v in server.counters().items() if v}
        print(f"{PROG}: stopped; ticks {server.ticks}, overruns {server.tick_overruns}, "
              f"max tick gap {1000 * server.max_tick_gap_s:.0f} ms; counters {counters}", file=sys.stderr, flush=True)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `mock-vehicle` console script."""
    args = build_parser().parse_args(argv)
    try:
        cfg = make_config(args)
        code = asyncio.run(serve(cfg, quiet=args.quiet))
    except (CliError, ConfigError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 0
    return code


if __name__ == "__main__":
    sys.exit(main())
