"""What MavsdkLink tells the vehicle: commands, modes, arming, take-off and velocity setpoints.

Action arms, takes off, lands, returns and holds. On PX4 Offboard carries take_control and the
velocity setpoints (MAVSDK resends the last one at 20 Hz while offboard is active, type_mask 2503:
velocity + yaw, the yaw held at the heading of take_control). On ArduPilot take_control is
DO_SET_MODE GUIDED and the setpoints go out through MavlinkDirect with type_mask 3527 (see
take_control for why); the link's ``setpoints`` ("auto", "offboard", "direct") overrides the choice.
Every mode change and arm/disarm is confirmed by the HEARTBEAT.
"""

from __future__ import annotations

import asyncio
import json
import math
from typing import Any, Awaitable, Callable

from shiner_uav.link import modes
from shiner_uav.link.base import (AUTOPILOT_COMPONENT, MAV_RESULT_ACCEPTED, NO_ACK, OWN_COMPONENT, TYPE_MASK_VELOCITY,
                                  CommandRejected, LinkAttributes, LinkError, check_velocity_ned)

MAV_CMD_DO_SET_MODE = 176
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_FRAME_LOCAL_NED = 1


def _mav_result_of(result_name: str) -> int:
    """A MAVSDK Action/Offboard result name -> the nearest MAV_RESULT (-1: no answer)."""
    return {"COMMAND_DENIED": 2, "COMMAND_DENIED_LANDED_STATE_UNKNOWN": 2, "COMMAND_DENIED_NOT_LANDED": 2,
            "TIMEOUT": NO_ACK, "UNSUPPORTED": 3, "BUSY": 1, "NO_SYSTEM": NO_ACK,
            "CONNECTION_ERROR": NO_ACK}.get(result_name, 4)


class MavsdkCommands(LinkAttributes):
    """The VehicleLink commands over MAVSDK. Besides LinkAttributes the link provides: setpoints,
    _system, _plugins, _heading_deg, _offboard_yaw_deg (degrees), _setpoint (the last one, m/s NED),
    _t0 (link clock s at open), _timed and _threadsafe."""

    setpoints: str
    _system: Any
    _plugins: dict[str, Any]
    _heading_deg: float
    _offboard_yaw_deg: float
    _setpoint: tuple[float, float, float]
    _t0: float
    _timed: Callable[[Awaitable[Any], float, str], Awaitable[Any]]
    _threadsafe: Callable[..., None]

    def _require_system(self) -> None:
        if self._system is None:
            raise LinkError(f"not connected to system {self.sysid}: call wait_heartbeat() first")

    async def command_long(self, command: int, params: tuple[float, ...] = ()) -> int:
        """COMMAND_LONG through MavlinkDirect (MAVSDK retries); the MAV_RESULT, or -1 if no ACK came."""
        self._require_system()
        from mavsdk.plugins.mavlink_direct import MavlinkDirectResult, MavlinkMessage

        p = (tuple(float(x) for x in params) + (0.0,) * 7)[:7]
        fields = {"target_system": self.sysid, "target_component": AUTOPILOT_COMPONENT, "command": int(command),
                  "confirmation": 0}
        fields.update({f"param{i + 1}": v for i, v in enumerate(p)})
        text = json.dumps(fields)
        msg = MavlinkMessage("COMMAND_LONG", self.sysid, OWN_COMPONENT, self.sysid, AUTOPILOT_COMPONENT, text)
        fut: asyncio.Future = asyncio.get_running_loop().create_future()

        def done(result: Any, ack: Any, _u: Any = None) -> None:
            self._threadsafe(lambda: fut.done() or fut.set_result((result, ack)))

        self._plugins["direct"].send_command_async(msg, done)
        result, ack = await self._timed(fut, self.command_timeout_s, f"command {modes.command_name(command)}")
        if result != MavlinkDirectResult.SUCCESS:
            return NO_ACK
        return int(json.loads(ack.fields_json).get("result", 4))

    async def _action(self, name: str, command: int, *args: Any) -> None:
        """Action.<name>(*args) off the loop (it blocks); CommandRejected as the MAV_CMD it sends."""
        from mavsdk.plugins.action import ActionError

        action = self._plugins["action"]
        loop = asyncio.get_running_loop()
        try:
            await self._timed(loop.run_in_executor(None, lambda: getattr(action, name)(*args)),
                              self.command_timeout_s, f"action {name}")
        except ActionError as exc:
            raise CommandRejected(command, _mav_result_of(exc.result.name), f"mavsdk {name}: {exc.result.name}") from exc

    async def _confirm(self, predicate: Callable[[], bool], what: str) -> None:
        """Wait for a HEARTBEAT after which predicate holds; LinkError after mode_confirm_timeout_s."""
        if predicate():
            return
        if await self._waiters.first(lambda e: e == "heartbeat" and predicate(), self.mode_confirm_timeout_s) is None:
            raise LinkError(f"{what} accepted but the HEARTBEAT still shows {self._fields['mode']}"
                            f"{' armed' if self._fields['armed'] else ' disarmed'} after "
                            f"{self.mode_confirm_timeout_s:g} s")

    def _request_data_stream(self, group: int, rate_hz: float) -> None:
        from mavsdk.plugins.mavlink_direct import MavlinkMessage

        text = json.dumps({"target_system": self.sysid, "target_component": AUTOPILOT_COMPONENT,
                           "req_stream_id": group, "req_message_rate": max(1, int(round(rate_hz))), "start_stop": 1})
        self._plugins["direct"].send_message(
            MavlinkMessage("REQUEST_DATA_STREAM", self.sysid, OWN_COMPONENT, self.sysid, AUTOPILOT_COMPONENT, text))

    def _offboard_setpoints(self) -> bool:
        """Whether setpoints go through MAVSDK Offboard (PX4, or forced) or as raw MavlinkDirect messages."""
        if self.setpoints == "offboard":
            return True
        if self.setpoints == "direct":
            return False
        return self.flavour == modes.PX4

    async def take_control(self) -> None:
        """PX4: Offboard.set_velocity_ned (the last setpoint, or zero), then Offboard.start (DO_SET_MODE
        [1, 6, 0]). ArduPilot: DO_SET_MODE GUIDED through MavlinkDirect, without Offboard, because MAVSDK's
        Offboard repeats the last setpoint at 20 Hz, which on ArduPilot cancels a GUIDED take-off and keeps
        GUID_TIMEOUT from ever braking a vehicle whose agent hangs. Confirmed by the HEARTBEAT."""
        self._require_system()
        if self.flavour is None:
            raise LinkError(f"cannot take control: no HEARTBEAT from system {self.sysid} yet")
        want = modes.control_mode(self.flavour)
        if modes.modes_match(self.flavour, want, self._fields["mode"]) and not self._offboard_setpoints():
            return
        self._offboard_yaw_deg = self._heading_deg
        if self._offboard_setpoints():
            from mavsdk.plugins.offboard import OffboardError, VelocityNedYaw

            offboard = self._plugins["offboard"]
            loop = asyncio.get_running_loop()
            try:
                offboard.set_velocity_ned(VelocityNedYaw(*self._setpoint, self._offboard_yaw_deg))
                await self._timed(loop.run_in_executor(None, offboard.start), self.command_timeout_s,
                                  "offboard start")
            except OffboardError as exc:
                raise CommandRejected(MAV_CMD_DO_SET_MODE, _mav_result_of(exc.result.name),
                                      f"mavsdk offboard start: {exc.result.name}") from exc
        else:
            result = await self.command_long(MAV_CMD_DO_SET_MODE, modes.do_set_mode_params(self.flavour, want))
            if result != MAV_RESULT_ACCEPTED:
                raise CommandRejected(MAV_CMD_DO_SET_MODE, result, f"mode {want}")
        await self._confirm(lambda: self._fields["mode"] == want, f"mode {want}")

    async def set_mode(self, mode: str) -> None:
        """LAND: Action.land; RTL: Action.return_to_launch; HOLD on PX4 and BRAKE: Action.hold
        (MAVSDK's hold is BRAKE on ArduPilot); GUIDED/OFFBOARD: take_control; others: DO_SET_MODE.
        Confirmed by the HEARTBEAT showing the mode."""
        self._require_system()
        flavour = self.flavour
        wanted = modes.normalise_mode(mode)
        try:
            modes.do_set_mode_params(flavour, wanted)  # validates the name for the flavour
        except ValueError as exc:
            raise LinkError(str(exc)) from exc
        if modes.modes_match(flavour, wanted, self._fields["mode"]):
            return
        if wanted in ("GUIDED", "OFFBOARD"):
            await self.take_control()
            return
        if wanted == "LAND":
            await self._action("land", MAV_CMD_NAV_LAND)
        elif wanted == "RTL":
            await self._action("return_to_launch", MAV_CMD_NAV_RETURN_TO_LAUNCH)
        elif wanted == "BRAKE" or (wanted in ("HOLD", "LOITER") and flavour == modes.PX4):
            await self._action("hold", MAV_CMD_DO_SET_MODE)
        else:
            result = await self.command_long(MAV_CMD_DO_SET_MODE, modes.do_set_mode_params(flavour, wanted))
            if result != MAV_RESULT_ACCEPTED:
                raise CommandRejected(MAV_CMD_DO_SET_MODE, result, f"mode {wanted}")
        await self._confirm(lambda: modes.modes_match(flavour, wanted, self._fields["mode"]), f"mode {wanted}")

    async def arm(self) -> None:
        """Action.arm, confirmed by the HEARTBEAT's armed flag."""
        self._require_system()
        await self._action("arm", MAV_CMD_COMPONENT_ARM_DISARM)
        await self._confirm(lambda: self._fields["armed"], "arm")

    async def disarm(self) -> None:
        """Action.disarm, confirmed by the HEARTBEAT's armed flag."""
        self._require_system()
        await self._action("disarm", MAV_CMD_COMPONENT_ARM_DISARM)
        await self._confirm(lambda: not self._fields["armed"], "disarm")

    async def takeoff(self, relative_alt_m: float) -> None:
        """Action.set_takeoff_altitude + Action.takeoff; returns when ACCEPTED (climb not awaited).

        ArduPilot: MAVSDK switches to GUIDED and sends NAV_TAKEOFF with param7 = relative_alt_m above
        home. PX4: MAVSDK sets the MIS_TAKEOFF_ALT parameter (PARAM_SET) and sends NAV_TAKEOFF with NaN
        parameters; PX4 then flies AUTO.TAKEOFF and leaves OFFBOARD, so on PX4 the agent may rather
        climb with velocity setpoints in OFFBOARD. (MavlinkDirect cannot carry NaN: its JSON has none.)
        """
        self._require_system()
        if not math.isfinite(relative_alt_m) or relative_alt_m <= 0:
            raise ValueError(f"relative_alt_m must be a positive number, got {relative_alt_m}")
        await self._action("set_takeoff_altitude", MAV_CMD_NAV_TAKEOFF, float(relative_alt_m))
        await self._action("takeoff", MAV_CMD_NAV_TAKEOFF)

    def send_velocity_ned(self, vn_mps: float, ve_mps: float, vd_mps: float) -> None:
        """PX4: Offboard.set_velocity_ned (sent at once; MAVSDK repeats it at 20 Hz while offboard is
        active; type_mask 2503, yaw held). ArduPilot: SET_POSITION_TARGET_LOCAL_NED through MavlinkDirect,
        frame LOCAL_NED, type_mask 3527, exactly as the pymavlink backend sends it."""
        check_velocity_ned(vn_mps, ve_mps, vd_mps)
        self._setpoint = (float(vn_mps), float(ve_mps), float(vd_mps))
        if self._system is None:
            self.counters["send_dropped"] += 1
            return
        try:
            if self._offboard_setpoints():
                from mavsdk.plugins.offboard import VelocityNedYaw

                self._plugins["offboard"].set_velocity_ned(VelocityNedYaw(*self._setpoint, self._offboard_yaw_deg))
            else:
                from mavsdk.plugins.mavlink_direct import MavlinkMessage

                text = json.dumps({
                    "time_boot_ms": int((self.clock.now() - self._t0) * 1000.0) & 0xFFFFFFFF,
                    "target_system": self.sysid, "target_component": AUTOPILOT_COMPONENT,
                    "coordinate_frame": MAV_FRAME_LOCAL_NED, "type_mask": TYPE_MASK_VELOCITY,
                    "x": 0.0, "y": 0.0, "z": 0.0,
                    "vx": self._setpoint[0], "vy": self._setpoint[1], "vz": self._setpoint[2],
                    "afx": 0.0, "afy": 0.0, "afz": 0.0, "yaw": 0.0, "yaw_rate": 0.0})
                self._plugins["direct"].send_message(MavlinkMessage(
                    "SET_POSITION_TARGET_LOCAL_NED", self.sysid, OWN_COMPONENT, self.sysid, AUTOPILOT_COMPONENT, text))
            self.counters["setpoints"] += 1
        except Exception:  # OffboardError / MavlinkDirectError: the link is down; the agent's failsafes act
            self.counters["send_dropped"] += 1
