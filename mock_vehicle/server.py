"""The mock's process: N emulated vehicles on one asyncio event loop, each with its links.

Every vehicle is an Autopilot (sans-IO) with its links (links.py), its signing policy
(signing.py) and its faults; the server ticks them all at --tick-hz from one physics
fleet, writes the ground-truth record and the event log. What a vehicle broadcasts goes
to every link, a reply to the link that asked. Bad input is counted, never raised.
"""

from __future__ import annotations

import asyncio
import csv
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Callable

import numpy as np

from mock_vehicle.autopilot import Autopilot
from mock_vehicle.faults import FaultPlan, VehicleFaults
from mock_vehicle.links import Endpoint, Link, UdpProtocol, load_signing_key, parse_endpoint  # noqa: F401 (CLI, tests)
from mock_vehicle.physics import Fleet
from mock_vehicle.signing import ONE_MINUTE, SigningPolicy, signing_timestamp_now
from shiner_uav.core.geodesy import GeoPoint

RECORD_COLUMNS = ["time_s", "sysid", "north_m", "east_m", "down_m", "vn_mps", "ve_mps", "vd_mps", "mode", "armed", "brightness"]


class VehicleHost:
    """An autopilot with its links and faults."""

    def __init__(self, server: Server, autopilot: Autopilot, endpoints: list[Endpoint], signing_key: bytes | None,
                 faults: VehicleFaults | None, usb_link: int | None = None) -> None:
        self.server = server
        self.autopilot = autopilot
        self.faults = faults
        self.signing = SigningPolicy(usb_link)
        if signing_key is not None:  # a key provisioned earlier (SETUP_SIGNING stores it across boots)
            autopilot.signing_key = signing_key
            autopilot.signing_timestamp = signing_timestamp_now()
            self.signing.set_key(signing_key, autopilot.signing_timestamp)
        self.links = [Link(self, i, ep) for i, ep in enumerate(endpoints)]
        self.counters: dict[str, int] = {
            "packets_in": 0, "packets_out": 0, "bad_data": 0, "truncated": 0, "unknown_msgid": 0, "dropped_rx": 0,
            "dropped_tx": 0, "send_errors": 0, "socket_errors": 0, "handler_errors": 0, "encode_errors": 0,
            "encode_clamped": 0,
        }

    def apply_signing(self) -> None:
        """A SETUP_SIGNING was accepted: the key and timestamp (+60 s, GCS_Signing.cpp) take effect on every link."""
        ap = self.autopilot
        ap.signing_changed = False
        if ap.signing_key is None:
            self.signing.set_key(None, 0)
            return
        timestamp = ap.signing_timestamp + ONE_MINUTE
        if ap.estimator.gps_present:  # update_signing_timestamp: GPS time moves it forward
            timestamp = max(timestamp, signing_timestamp_now())
        self.signing.set_key(ap.signing_key, timestamp)

    def dispatch(self, out: list[tuple[int | None, Any]]) -> None:
        """Encode and send the autopilot's output (None = every link)."""
        if not out:
            return
        faults = self.faults
        lossy = faults is not None and faults.any_link_fault
        t_rel = time.monotonic() - self.server.t0
        loop = self.server.loop
        for link_id, msg in out:
            links = self.links if link_id is None else self.links[link_id:link_id + 1]
            for link in links:
                buf = link.encode(msg)
                if buf is None:
                    continue
                self.counters["packets_out"] += 1
                if lossy:
                    if faults.drop_tx(t_rel):
                        self.counters["dropped_tx"] += 1
                        continue
                    delay = faults.delay_s()
                    if delay > 0 and loop is not None:
                        loop.call_later(delay, link.write, buf)
                        continue
                link.write(buf)

    def flush(self) -> None:
        """Send what receive() queued (ACKs go out at once)."""
        ap = self.autopilot
        if ap.outbox:
            out = ap.outbox
            ap.outbox = []
            self.dispatch(out)
        if ap.signing_changed:
            self.apply_signing()
        self.server.drain_events(ap)

    def signing_counters(self) -> dict[str, int]:
        """Rejected packets by kind (unsigned, bad_signature, replay, old_timestamp, no_signing_streams)."""
        return dict(self.signing.counters)


@dataclass
class ServerConfig:
    """Everything the server needs; built by the CLI."""

    sysid: int = 1
    count: int = 1
    flavour: str = "ardupilot"
    endpoints: list[Endpoint] = field(default_factory=lambda: [Endpoint("udpin", "127.0.0.1", 14550)])
    origin: GeoPoint = field(default_factory=lambda: GeoPoint(lat_deg=-35.363261, lon_deg=149.165230, alt_m=584.0))
    spawn_ne_m: list[tuple[float, float]] = field(default_factory=list)
    params: dict[str, float] = field(default_factory=dict)
    field_obj: Any = None
    sensor_name: str = "LIGHT"
    sensor_rate_hz: float = 5.0
    record_path: Path | None = None
    record_rate_hz: float = 10.0
    events_path: Path | None = None
    signing_key: bytes | None = None
    signing_usb_link: int | None = None  # this link accepts unsigned packets (ArduPilot's channel 0, USB)
    faults: FaultPlan | None = None
    seed: int = 0
    tick_hz: float = 50.0
    physics_hz: float = 50.0


class Server:
    """Hosts every vehicle of the process."""

    def __init__(self, cfg: ServerConfig, log: Callable[[str], None] | None = None) -> None:
        self.cfg = cfg
        self.t0 = time.monotonic()
        self.unix_t0 = time.time()
        self.loop: asyncio.AbstractEventLoop | None = None
        self._log = log or (lambda text: None)
        spawn = np.zeros((cfg.count, 3))
        for k in range(cfg.count):
            spawn[k, :2] = cfg.spawn_ne_m[k] if k < len(cfg.spawn_ne_m) else (0.0, 0.0)
        self.fleet = Fleet(spawn, rate_hz=cfg.physics_hz, seed=cfg.seed)
        self.fleet.advance_to(self.t0)
        brightness: Callable[[float, float], float] | None = None
        if cfg.field_obj is not None:
            fobj = cfg.field_obj

            def sample(n: float, e: float) -> float:
                return float(fobj.brightness(np.array([n, e], dtype=float)))

            brightness = sample

        self.hosts: list[VehicleHost] = []
        for k in range(cfg.count):
            sysid = cfg.sysid + k
            faults = cfg.faults.for_vehicle(sysid) if cfg.faults is not None else None
            ap = Autopilot(
                sysid, cfg.flavour, self.fleet.body(k), cfg.origin, params=cfg.params, field=brightness,
                sensor_name=cfg.sensor_name, sensor_rate_hz=cfg.sensor_rate_hz, faults=faults, start_s=self.t0,
                links=tuple(range(len(cfg.endpoints))), unix_time_offset_s=self.unix_t0 - self.t0,
            )
            self.hosts.append(VehicleHost(self, ap, [ep.shifted(k) for ep in cfg.endpoints], cfg.signing_key, faults,
                                          cfg.signing_usb_link))
        self._events_fh: IO[str] | None = None
        self._record_fh: IO[str] | None = None
        self._record_writer: Any = None
        self._servers: list[asyncio.AbstractServer] = []
        self.ticks = 0
        self.tick_overruns = 0
        self.max_tick_gap_s = 0.0
        self._last_tick_s = 0.0

    def log_error(self, text: str) -> None:
        """Report a problem on stderr (never raises)."""
        self._log(text)

    # -- lifecycle --
    async def start(self) -> None:
        """Bind or connect every link; raises OSError naming the endpoint on failure."""
        self.loop = asyncio.get_running_loop()
        for host in self.hosts:
            for link in host.links:
                await self._open(link)
        if self.cfg.events_path is not None:
            self._events_fh = open(self.cfg.events_path, "w", encoding="utf-8")
        if self.cfg.record_path is not None:
            self._record_fh = open(self.cfg.record_path, "w", encoding="utf-8", newline="")
            self._record_writer = csv.writer(self._record_fh)
            self._record_writer.writerow(RECORD_COLUMNS)

    async def _open(self, link: Link) -> None:
        ep = link.endpoint
        loop = self.loop
        assert loop is not None
        try:
            if ep.kind == "udpin":
                link.transport, _ = await loop.create_datagram_endpoint(lambda: UdpProtocol(link), local_addr=(ep.host, ep.port))
            elif ep.kind == "udpout":
                link.transport, _ = await loop.create_datagram_endpoint(lambda: UdpProtocol(link), remote_addr=(ep.host, ep.port))
            else:
                server = await asyncio.start_server(lambda r, w: self._tcp_client(link, r, w), ep.host, ep.port)
                self._servers.append(server)
        except OSError as exc:
            raise OSError(f"cannot open {ep}: {exc.strerror or exc}") from None

    async def _tcp_client(self, link: Link, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        parser = Link.new_parser()
        link.tcp_writers.append(writer)
        try:
            while True:
                data = await reader.read(4096)
                if not data:
                    break
                if link.host.autopilot.dead:
                    continue
                link.host.counters["packets_in"] += 1
                faults = link.host.faults
                if faults is not None and faults.any_link_fault:
                    if faults.drop_rx(time.monotonic() - self.t0):
                        link.host.counters["dropped_rx"] += 1
                        continue
                    if faults.latency_s > 0:  # fixed delay only: a byte stream must stay in order
                        asyncio.get_running_loop().call_later(faults.latency_s, link.feed, data, True, parser)
                        continue
                link.feed(data, True, parser)
        except (ConnectionError, OSError):
            pass
        finally:
            if writer in link.tcp_writers:
                link.tcp_writers.remove(writer)
            writer.close()

    async def run(self, stop: asyncio.Event) -> None:
        """Tick every vehicle at tick_hz until stop is set."""
        period = 1.0 / self.cfg.tick_hz
        record_period = 1.0 / self.cfg.record_rate_hz if self._record_writer is not None else math.inf
        next_tick = time.monotonic()
        next_record = next_tick
        try:
            while not stop.is_set():
                now = time.monotonic()
                self.tick(now)
                if now >= next_record:
                    self.record(now)
                    next_record += record_period
                    if next_record < now:
                        next_record = now + record_period
                next_tick += period
                delay = next_tick - time.monotonic()
                if delay < 0:
                    self.tick_overruns += 1
                    next_tick = time.monotonic()
                    delay = 0
                await asyncio.sleep(delay)  # stop is seen within one tick period
        finally:
            pass

    def tick(self, now: float) -> None:
        """One tick of every vehicle: physics once for the fleet, then each autopilot."""
        if self.ticks:
            self.max_tick_gap_s = max(self.max_tick_gap_s, now - self._last_tick_s)
        self._last_tick_s = now
        self.ticks += 1
        self.fleet.advance_to(now)
        for host in self.hosts:
            ap = host.autopilot
            try:
                out = ap.tick(now)
                host.dispatch(out)
            except Exception as exc:  # a bug must not take down the other vehicles
                host.counters["handler_errors"] += 1
                self.log_error(f"sysid {ap.sysid}: tick error: {exc!r}")
            if ap.signing_changed:
                host.apply_signing()
            self.drain_events(ap)

    def drain_events(self, ap: Autopilot) -> None:
        """Write the autopilot's events as JSON lines."""
        if not ap.events:
            return
        events = ap.events
        ap.events = []
        if self._events_fh is None:
            return
        for ev in events:
            row = {"time_s": round(ev.time_s - self.t0, 3), "unix_s": round(self.unix_t0 + ev.time_s - self.t0, 3),
                   "sysid": ev.sysid, "event": ev.event}
            row.update(ev.data)
            self._events_fh.write(json.dumps(row) + "\n")
        self._events_fh.flush()

    def record(self, now: float) -> None:
        """One ground-truth row per vehicle."""
        if self._record_writer is None:
            return
        pos, vel = self.fleet.pos, self.fleet.vel
        if self.cfg.field_obj is not None:
            bright = np.asarray(self.cfg.field_obj.brightness(pos[:, :2]), dtype=float).reshape(-1)
        else:
            bright = None
        t = round(now - self.t0, 3)
        rows = []
        for k, host in enumerate(self.hosts):
            ap = host.autopilot
            p, v = pos[k], vel[k]
            rows.append([
                t, ap.sysid, f"{p[0]:.3f}", f"{p[1]:.3f}", f"{p[2]:.3f}", f"{v[0]:.3f}", f"{v[1]:.3f}", f"{v[2]:.3f}",
                "DEAD" if ap.dead else ap.mode_name, int(ap.armed), "" if bright is None else f"{bright[k]:.6g}",
            ])
        self._record_writer.writerows(rows)
        self._record_fh.flush()

    async def close(self) -> None:
        """Close sockets and files."""
        for host in self.hosts:
            for link in host.links:
                if link.transport is not None:
                    link.transport.close()
                for w in link.tcp_writers:
                    w.close()
        for server in self._servers:
            server.close()
        for server in self._servers:
            try:
                await asyncio.wait_for(server.wait_closed(), 1.0)
            except (asyncio.TimeoutError, Exception):
                pass
        for host in self.hosts:
            self.drain_events(host.autopilot)
        if self._events_fh is not None:
            self._events_fh.close()
        if self._record_fh is not None:
            self._record_fh.close()

    def counters(self) -> dict[str, int]:
        """Sum of every vehicle's transport and autopilot counters."""
        total: dict[str, int] = {}
        for host in self.hosts:
            for d in (host.counters, host.autopilot.counters, host.signing.counters):
                for k, v in d.items():
                    total[k] = total.get(k, 0) + v
        return total
