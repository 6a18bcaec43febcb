"""`shiner-uav agent`: one vehicle's control loop over MAVLink and Zenoh (runs on the companion)."""

from __future__ import annotations

import argparse
import asyncio
import gc
import json
import logging
import math
import signal
import sys
import time
from typing import Any

from shiner_uav.config import ConfigError, UsageError, config_dir

DEFAULT_CONFIG = "agent.toml"
EPILOG = """\
lifecycle: connecting, waiting_healthy (GPS fix, EKF position, pre-arm checks, sensor: as the
autopilot reports them), waiting_go (the operator's go; --go now gives it at start), taking_control,
arming (retried within timeouts.arm_window_s, the autopilot's reason in the log), takeoff, ready
(--wait-swarm), swarming, ending, landing, done; hold (the operator's hold, or own position/sensor
stale: zero velocity, a stale one lands after timeouts.hold_then_land_s) and failsafe (a pilot or
the autopilot's failsafe changed the mode: stop sending, wait or exit; heartbeat lost: stop,
reconnect). A log line every timeouts.waiting_log_s says what the agent still waits for.
run length: --steps N or --duration S, else [run] duration_s of the config (60 s as shipped).
hard limits (before taking control): hard_limits.max_distance_m from the reference point, the
sysid's layer under hard_limits.ceiling_m, inside the fence. No reference point configured: the
operator's go brings one; with --go now the vehicle's own home is used (and logged).
SIGINT/SIGTERM: the end action (land by default), then exit; a second signal exits at once.
bus security: --keyring DIR (signed and verified; commands only from the operator key) or
--insecure / [bus] insecure = true (unsigned, logged loudly); with neither the agent refuses to
start, except with --go now (a bench run without an operator: unsigned, logged loudly). Operator commands (shiner-uav swarm go|hold|resume|land|rtl) are acknowledged on
shiner/<swarm>/ack/<sysid>; a status goes out at 1 Hz on shiner/<swarm>/status/<sysid>.

exit status: 0 end action completed (landed and disarmed) or stopped on the ground, 1 could not
connect / get healthy / take control / arm / land, 2 bad flag or config, 3 a pilot took over,
4 a failsafe ended the flight (stale data, battery, take-off, the autopilot's own failsafe),
5 autopilot heartbeat lost (or it came back rebooted), 6 refused by a hard limit (distance from
the reference, ceiling, outside the fence), 130 a second signal.
"""


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("agent", help="fly one vehicle of the swarm (companion computer)",
                              description=__doc__, epilog=EPILOG,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sysid", type=int, required=True, help="the vehicle's MAVLink system id (1-255)")
    p.add_argument("--connect", required=True,
                   help="MAVLink connection: udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, /dev/ttyX,BAUD")
    p.add_argument("--config", default=None, help="agent TOML (default: configs/agent.toml)")
    from shiner_uav.commands.bus_security import add_bus_flags

    add_bus_flags(p, "this drone's keyring bundle (shiner-uav keys export --sysid N): its own secret key and the "
                     "roster; every state, status and ack is signed, only verified states and operator commands "
                     "are used")
    p.add_argument("--go", choices=("operator", "now"), default="operator",
                   help="when to take off: 'operator' (default) waits healthy on the ground for the operator's go; "
                        "'now' takes off as soon as the vehicle is healthy (tests, a single bench vehicle)")
    run_len = p.add_mutually_exclusive_group()
    run_len.add_argument("--steps", type=int, default=None, help="rule steps to fly, then the end action")
    run_len.add_argument("--duration", type=float, default=None,
                         help="seconds to swarm, then the end action (default: [run] duration_s)")
    p.add_argument("--seed", type=int, default=0, help="random seed; noise stream is agent_rng(seed, sysid)")
    p.add_argument("--record", default=None, metavar="DIR", help="flight record and tlog directory")
    p.add_argument("--log-format", choices=("text", "json"), default="text", help="stdout log format")
    p.add_argument("--backend", choices=("pymavlink", "mavsdk"), default="pymavlink", help="MAVLink backend")
    p.add_argument("--signing-key", default=None, metavar="FILE",
                   help="MAVLink 2 signing key file (64 hex digits, 32 bytes or a passphrase; overrides "
                        "[link] signing_key); pymavlink backend only")
    p.add_argument("--no-arm", action="store_true", help="attach to a vehicle already flying in GUIDED/OFFBOARD")
    p.add_argument("--wait-swarm", type=int, default=1, metavar="N",
                   help="at the layer, wait until N vehicles (self included) are ready before stepping")
    p.add_argument("--zenoh-config", default=None, metavar="PATH", help="Zenoh JSON5 config (overrides the TOML)")
    # the field test's fault matrix (hidden)
    p.add_argument("--fault-clock-offset-s", type=float, default=0.0, help=argparse.SUPPRESS)
    p.add_argument("--fault-bus-rx-loss", type=float, default=0.0, help=argparse.SUPPRESS)
    p.set_defaults(run=run)


def _check_args(args: argparse.Namespace) -> None:
    if not 1 <= args.sysid <= 255:
        raise UsageError(f"--sysid must be 1-255, got {args.sysid}")
    if not math.isfinite(args.fault_clock_offset_s):
        raise UsageError(f"--fault-clock-offset-s must be finite, got {args.fault_clock_offset_s}")
    if not (math.isfinite(args.fault_bus_rx_loss) and 0.0 <= args.fault_bus_rx_loss <= 1.0):
        raise UsageError(f"--fault-bus-rx-loss must be within [0, 1], got {args.fault_bus_rx_loss}")
    if args.steps is not None and args.steps < 1:
        raise UsageError(f"--steps must be >= 1, got {args.steps}")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise UsageError(f"--duration must be > 0 seconds, got {args.duration}")
    if args.seed < 0:
        raise UsageError(f"--seed must be >= 0, got {args.seed}")
    if args.wait_swarm < 1:
        raise UsageError(f"--wait-swarm must be >= 1, got {args.wait_swarm}")
    from shiner_uav.link.base import LinkError
    from shiner_uav.link.connstr import parse_connection

    try:
        parse_connection(args.connect)
    except LinkError as exc:
        raise UsageError(f"--connect: {exc}") from None
    if args.zenoh_config is not None:
        from shiner_uav.bus.base import BusError
        from shiner_uav.bus.zenoh_bus import resolve_zenoh_config

        try:
            resolve_zenoh_config(args.zenoh_config)
        except BusError as exc:
            raise UsageError(f"--zenoh-config: {exc}") from None


class LogEmitter:
    """Writes log events to stdout: one JSON object per line, or a readable text line."""

    def __init__(self, sysid: int, fmt: str, stream: Any = None) -> None:
        self.sysid = sysid
        self.fmt = fmt
        self.stream = stream or sys.stdout

    def __call__(self, event: dict[str, Any]) -> None:
        line = {"t": time.time(), "sysid": self.sysid, **event}
        if self.fmt == "json":
            text = json.dumps(line, separators=(",", ":"), default=str)
        else:
            text = self._text(line)
        try:
            self.stream.write(text + "\n")
            self.stream.flush()
        except (BrokenPipeError, ValueError):  # stdout gone: keep flying, stop logging
            pass

    @staticmethod
    def _text(e: dict[str, Any]) -> str:
        stamp = time.strftime("%H:%M:%S", time.localtime(e["t"])) + f".{int(e['t'] * 1000) % 1000:03d}"
        head = f"{stamp} agent {e['sysid']}:"
        kind = e.get("event")
        if kind == "phase":
            return f"{head} phase {e['phase']}"
        if kind == "step":
            return (f"{head} step {e['k'] + 1}/{e['steps'] or '-'} at ({e['north_m']:.1f}, {e['east_m']:.1f}) m "
                    f"brightness {e['brightness']:.3g}, {e['neighbours']} neighbours, "
                    f"compute {e['compute_s'] * 1e3:.2f} ms{' LATE' if e['deadline_miss'] else ''}")
        if kind == "failsafe":
            detail = f" ({e['detail']})" if e.get("detail") else ""
            return f"{head} FAILSAFE {e['kind']}{detail}: {e['action']}"
        if kind == "exit":
            return f"{head} exit {e['code']}: {e['reason']}"
        if kind == "waiting":
            says = f" (autopilot: {e['autopilot']})" if e.get("autopilot") else ""
            return f"{head} {e['phase']}: waiting for {', '.join(e['for'])}{says}"
        if kind == "autopilot":
            return f"{head} autopilot says: {e['text']}"
        if kind == "security":
            return f"{head} {'' if e['secure'] else 'WARNING: '}{e['message']}"
        if kind == "operator":
            verdict = "accepted" if e["accepted"] else "refused"
            return f"{head} operator {e['kind']} {verdict} in {e['phase']}: {e['detail']}"
        rest = {k: v for k, v in e.items() if k not in ("t", "sysid", "event")}
        return f"{head} {kind}: {rest.get('message', rest)}"


_BUS_POLL_TICKS = 2.0
"""The runner polls the bus at every tick (at least resend_hz) and before each step; the
session's own timed poll is only a backstop, this many tick periods after the last poll, so
the loop does not wake up a second time for it."""


def _limit_malloc_arenas(arenas: int = 2) -> None:
    """glibc: at most `arenas` malloc arenas. Zenoh's many threads call into Python and would
    otherwise each grow an arena of their own (measured: RSS +15 MB over two minutes, then flat)."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(-8, arenas)  # M_ARENA_MAX
    except (OSError, AttributeError):  # not glibc: nothing to tune
        pass


def run(args: argparse.Namespace) -> int:
    _check_args(args)
    _limit_malloc_arenas()
    from shiner_uav.agent.config import load_agent_config

    from shiner_uav.commands.bus_security import resolve_bus

    cfg = load_agent_config(args.config or (config_dir() / DEFAULT_CONFIG))
    args.bus_choice = resolve_bus(args, args.sysid, config_insecure=cfg.bus.insecure, bench=args.go == "now")
    args.signing_key_bytes = _signing_key(args, cfg)
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr,
                        format=f"agent {args.sysid} %(levelname)s %(name)s: %(message)s")
    return asyncio.run(_main(args, cfg))


def _signing_key(args: argparse.Namespace, cfg: Any) -> bytes | None:
    """The MAVLink 2 signing key (flag, else config), read now; one-line errors naming the source."""
    path, source = (args.signing_key, "--signing-key") if args.signing_key else (cfg.link.signing_key, "[link] signing_key")
    if not path:
        return None
    if args.backend == "mavsdk":
        raise UsageError(f"{source}: the mavsdk backend cannot sign MAVLink; use --backend pymavlink")
    from shiner_uav.link.base import LinkError
    from shiner_uav.link.pymavlink_link import load_signing_key

    try:
        return load_signing_key(path)
    except OSError as exc:
        raise UsageError(f"{source} {path}: cannot read: {exc.strerror or exc}") from None
    except LinkError as exc:
        raise UsageError(f"{source}: {exc}") from None


async def _main(args: argparse.Namespace, cfg: Any) -> int:
    from shiner_uav.agent.record import FlightRecorder
    from shiner_uav.agent.runner import AgentRunner
    from shiner_uav.agent.sensor import LocalSensor
    from shiner_uav.bus import open_bus
    from shiner_uav.bus.cells import cell_grid
    from shiner_uav.bus.base import BusError
    from shiner_uav.clock import MonotonicClock
    from shiner_uav.link import LinkError, SensorSpec, open_link

    clock = MonotonicClock()
    s = cfg.sensor
    if s.source == "named_value":
        spec = SensorSpec(kind="named_value", name=s.name)
    elif s.source == "message":
        spec = SensorSpec(kind="message", message=s.message, field=s.field)
    else:
        spec = SensorSpec()
    recorder = FlightRecorder(args.record, args.sysid) if args.record else None
    tlog = FlightRecorder.tlog_path(args.record, args.sysid) if args.record else None
    try:
        extra = {"signing_key": args.signing_key_bytes} if args.signing_key_bytes is not None else {}
        link = open_link(args.backend, args.connect, args.sysid, clock, spec, tlog, **extra)
    except (LinkError, ValueError) as exc:
        raise UsageError(f"--connect/--backend: {exc}") from None
    except ImportError as exc:
        raise UsageError(f"--backend {args.backend}: not available ({exc})") from None
    zenoh_cfg = args.zenoh_config or (cfg.bus.zenoh_config or None)
    choice = args.bus_choice
    emit = LogEmitter(args.sysid, args.log_format)
    emit({"event": "security", "secure": choice.secure, "message": choice.description})
    try:
        # the rx-loss fault lives in the bus: every received payload (states, commands) may be lost
        bus = open_bus("zenoh", choice.swarm, args.sysid, config_path=zenoh_cfg, security=choice.security,
                       rx_loss=args.fault_bus_rx_loss, seed=args.seed * 256 + args.sysid,
                       cells=cell_grid(cfg.bus.cell_m, cfg.rule.radius_m, cfg.cell_margin_m()),
                       poll_s=_BUS_POLL_TICKS / cfg.setpoint.resend_hz, lazy_states=True)
    except BusError as exc:
        raise ConfigError(f"zenoh: {exc}") from None
    local = LocalSensor(s, clock) if s.source in ("file", "command") else None
    offset_s = args.fault_clock_offset_s
    unix_time = (lambda: time.time() + offset_s) if offset_s else time.time
    runner = AgentRunner(cfg, args.sysid, link, bus, clock, seed=args.seed, steps=args.steps,
                         duration_s=args.duration, no_arm=args.no_arm, wait_swarm=args.wait_swarm,
                         emit=emit, recorder=recorder, local_sensor=local, go_now=args.go == "now",
                         unix_time=unix_time, swarm=choice.swarm, require_authenticated=choice.secure)
    # everything long-lived exists now: keep it out of the collector's sweeps (fewer, shorter
    # pauses in the 10 Hz loop)
    gc.collect()
    gc.freeze()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, runner.request_stop, sig.name)
    return await runner.run()
