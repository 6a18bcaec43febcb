"""One agent's side of the position bus: its neighbours in the swarm frame, the swarm's time, its
own state out.

States received go into the neighbour table (bus.neighbours), stamped on the monotonic clock
and checked against the swarm time (the companion's unix clock corrected to the autopilot's GPS
time, clocks.py). States and the table carry the frame id of the reference point
(`wire.frame_id_of`): a neighbour flying around another reference point is refused rather than
mixed in. A secure bus opened with `lazy_states` holds states unverified until
`bus.verify_pending()` (`verify`); staleness is still judged on the receipt time, the delivery
delay of a state verified late subtracted. When the agent publishes and verifies is the
runner's choice (runner.py).
"""

from __future__ import annotations

import math
from typing import Callable

from shiner_uav.agent.actions import Emit
from shiner_uav.agent.clocks import ClockOffset
from shiner_uav.agent.config import AgentConfig
from shiner_uav.agent.controller import own_ned_m
from shiner_uav.agent.readiness import ReadyTimes
from shiner_uav.bus.base import Bus, BusError
from shiner_uav.bus.neighbours import NeighbourTable
from shiner_uav.bus.wire import WIRE_VERSION, FlightState, StateMessage, encode_state, frame_id_of, sysid_from_key
from shiner_uav.clock import Clock
from shiner_uav.core.geodesy import GeoPoint
from shiner_uav.link.base import VehicleState

_READY_STATES = frozenset({FlightState.READY, FlightState.SWARMING})
_CLOCK_OFFSET_LOG_S = 1.0  # a companion clock further off GPS time than this is logged


class SwarmView:
    """The neighbour table, READY times, frame id and swarm time of agent `sysid` on `bus`.

    `reference`: the swarm frame's reference point now (the lifecycle's, None until known);
    `counters`: the runner's, where "published" and "publish_errors" are counted; `log`: where
    a large clock offset is reported."""

    def __init__(self, cfg: AgentConfig, sysid: int, bus: Bus, clock: Clock, unix_time: Callable[[], float],
                 reference: Callable[[], GeoPoint | None], counters: dict[str, int], log: Emit) -> None:
        self.sysid = sysid
        self.bus = bus
        self.clock = clock
        self.unix_time = unix_time
        self.reference = reference
        self.counters = counters
        self.log = log
        self.table = NeighbourTable(sysid, cfg.bus.staleness_s)
        self.ready_times = ReadyTimes(sysid)
        self.clock_offset = ClockOffset()
        self.frame_id = 0
        self.published_state: FlightState | None = None  # of the last state published
        self.verified_s = -math.inf  # when the bus last verified its pending states
        self._frame_ref: GeoPoint | None = None
        self._offset_logged = False
        self._seq = 0
        self.poll: Callable[[], None] = getattr(bus, "poll", None) or (lambda: None)  # ZenohBus.poll
        self._verify_pending: Callable[[], int] = getattr(bus, "verify_pending", None) or (lambda: 0)
        self._delivery_delay_s: Callable[[], float] = lambda: getattr(bus, "delivery_delay_s", 0.0)
        self.sync_frame()
        bus.subscribe(self._on_payload)

    def _on_payload(self, key: str, payload: bytes) -> None:
        self.sync_frame()
        delay = self._delivery_delay_s()  # a state verified when used was received that long ago
        now = self.clock.now() - delay
        if self.table.offer(key, payload, now, self.swarm_unix() - delay):
            sysid = sysid_from_key(key)
            latest = self.table.latest(sysid)
            if latest is not None:
                self.ready_times.note(sysid, latest[0].flight_state in _READY_STATES, now)

    def sync_frame(self) -> None:
        """The frame id of the current reference point (0 while there is none) on the table."""
        ref = self.reference()
        if ref is not self._frame_ref:
            self._frame_ref = ref
            self.frame_id = 0 if ref is None else frame_id_of(ref.lat_deg, ref.lon_deg, ref.alt_m)
            self.table.frame_id = self.frame_id

    def verify(self) -> None:
        """Have a lazy secure bus verify the states it holds (each neighbour's newest)."""
        self.verified_s = self.clock.now()
        self._verify_pending()

    def swarm_unix(self) -> float:
        """Unix time of the swarm: the companion's clock corrected to the autopilot's GPS time."""
        return self.clock_offset.swarm_unix(self.unix_time())

    def track_clock(self, state: VehicleState) -> None:
        """Feed each new SYSTEM_TIME to the offset estimate; log a large offset once."""
        if not self.clock_offset.offer_report(state.system_time_unix_s, state.system_time_rx_s, self.unix_time(),
                                              self.clock.now()):
            return
        offset = self.clock_offset.offset_s
        if offset is not None and abs(offset) > _CLOCK_OFFSET_LOG_S and not self._offset_logged:
            self._offset_logged = True
            self.log({"event": "info", "message": f"the companion clock is {-offset:+.1f} s off the autopilot's "
                      "GPS time: bus stamps and the step grid use GPS time", "clock_offset_s": offset})

    def ready(self, now_s: float, wait_swarm: int) -> tuple[int, float | None]:
        """Vehicles ready now (self included) and when the wait_swarm-th became ready (readiness.py)."""
        ready_ids = [n.sysid for n in self.table.fresh(now_s) if n.flight_state in _READY_STATES]
        return 1 + len(ready_ids), self.ready_times.since_s(ready_ids, wait_swarm)

    def own_ned(self, state: VehicleState) -> tuple[float, float, float] | None:
        """The vehicle's (north_m, east_m, down_m) in the swarm frame; None without a reference or a position."""
        ref = self.reference()
        if ref is None or not all(map(math.isfinite, (state.lat_deg, state.lon_deg, state.alt_amsl_m))):
            return None
        if abs(state.lat_deg) < 1e-7 and abs(state.lon_deg) < 1e-7:
            return None  # lat = lon = 0: the autopilot has no position yet
        return own_ned_m(state.lat_deg, state.lon_deg, state.alt_amsl_m, ref)

    def publish(self, state: VehicleState, flight_state: FlightState) -> None:
        """Put this vehicle's state on the bus (nothing while it has no position in the frame)."""
        own = self.own_ned(state)
        if own is None:
            return
        sensor = state.sensor_value if state.sensor_value is not None and math.isfinite(state.sensor_value) else None
        self.sync_frame()
        msg = StateMessage(WIRE_VERSION, self.sysid, self._seq, self.swarm_unix(), own[0], own[1], own[2],
                           state.vn_mps, state.ve_mps, state.vd_mps, sensor, flight_state, self.frame_id)
        try:
            self.bus.set_position(own[0], own[1])  # the cell to publish in and listen around (no-op all-to-all)
            self.bus.publish(encode_state(msg))
            self.ready_times.note(self.sysid, msg.flight_state in _READY_STATES, self.clock.now())
            self.published_state = msg.flight_state
            self._seq += 1
            self.counters["published"] += 1
        except BusError:
            self.counters["publish_errors"] += 1
