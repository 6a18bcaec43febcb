"""What PymavlinkLink tells the vehicle: COMMAND_LONG with retries, modes, arming and take-off.

Each command goes to (sysid, 1) and waits for its COMMAND_ACK, 0.5 s per attempt and 3 retries by
default (as MAVSDK does); a mode change or arm/disarm is then confirmed by the HEARTBEAT.
"""

from __future__ import annotations

import asyncio
import math
from typing import Any, Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from shiner_uav.link import modes
from shiner_uav.link.base import (AUTOPILOT_COMPONENT, MAV_RESULT_ACCEPTED, NO_ACK, CommandRejected, LinkAttributes,
                                  LinkError)

MAV_RESULT_IN_PROGRESS = mavlink2.MAV_RESULT_IN_PROGRESS


class PymavlinkCommands(LinkAttributes):
    """The VehicleLink commands over pymavlink; command_timeout_s is per attempt. Besides
    LinkAttributes the link provides: command_retries, _command_lock and _send(msg)."""

    command_retries: int
    _command_lock: asyncio.Lock | None
    _send: Callable[[Any], None]

    async def command_long(self, command: int, params: tuple[float, ...] = ()) -> int:
        """Send COMMAND_LONG to (sysid, 1) with retries; the MAV_RESULT of the ACK, or -1 if none came."""
        if self._transport is None:
            raise LinkError("link is not open")
        p = (tuple(float(x) for x in params) + (0.0,) * 7)[:7]
        assert self._command_lock is not None
        async with self._command_lock:
            for attempt in range(self.command_retries + 1):
                def is_ack(m: Any) -> bool:
                    return m.get_type() == "COMMAND_ACK" and m.command == command

                waiting = asyncio.ensure_future(self._waiters.first(is_ack, self.command_timeout_s))
                await asyncio.sleep(0)  # the waiter is registered before the command goes out
                self._send(mavlink2.MAVLink_command_long_message(
                    self.sysid, AUTOPILOT_COMPONENT, command, min(attempt, 255), *p))
                ack = await waiting
                # IN_PROGRESS: the final ACK follows; keep waiting without resending
                extra = 0
                while ack is not None and ack.result == MAV_RESULT_IN_PROGRESS and extra < 20:
                    extra += 1
                    ack = await self._waiters.first(is_ack, max(self.command_timeout_s, 1.0))
                if ack is not None:
                    return int(ack.result)
            return NO_ACK

    async def command(self, command: int, params: tuple[float, ...] = ()) -> None:
        """command_long that raises CommandRejected unless the result is ACCEPTED."""
        result = await self.command_long(command, params)
        if result != MAV_RESULT_ACCEPTED:
            raise CommandRejected(command, result)

    def _request_data_stream(self, group: int, rate_hz: float) -> None:
        self._send(mavlink2.MAVLink_request_data_stream_message(
            self.sysid, AUTOPILOT_COMPONENT, group, max(1, int(round(rate_hz))), 1))

    async def set_mode(self, mode: str) -> None:
        """DO_SET_MODE for the flavour's number of the mode, confirmed by a HEARTBEAT showing it."""
        flavour = self.flavour
        try:
            params = modes.do_set_mode_params(flavour, mode)
        except ValueError as exc:
            raise LinkError(str(exc)) from exc
        if modes.modes_match(flavour, mode, self._fields["mode"]):
            return
        result = await self.command_long(mavlink2.MAV_CMD_DO_SET_MODE, params)
        if result not in (MAV_RESULT_ACCEPTED, NO_ACK):
            raise CommandRejected(mavlink2.MAV_CMD_DO_SET_MODE, result, f"mode {modes.normalise_mode(mode)}")
        msg = await self._waiters.first(
            lambda m: m.get_type() == "HEARTBEAT" and modes.modes_match(flavour, mode, self._fields["mode"]),
            self.mode_confirm_timeout_s)
        if msg is None:
            if result == NO_ACK:
                raise CommandRejected(mavlink2.MAV_CMD_DO_SET_MODE, NO_ACK, f"mode {modes.normalise_mode(mode)}")
            raise LinkError(f"mode {modes.normalise_mode(mode)} accepted but the HEARTBEAT still shows "
                            f"{self._fields['mode']} after {self.mode_confirm_timeout_s:g} s")

    async def take_control(self) -> None:
        """ArduPilot: GUIDED. PX4: OFFBOARD (DO_SET_MODE [1, 6, 0]); the caller must have streamed
        velocity setpoints faster than 2 Hz for more than 1 s first."""
        if self.flavour is None:
            raise LinkError(f"cannot take control: no HEARTBEAT from system {self.sysid} yet")
        await self.set_mode(modes.control_mode(self.flavour))

    async def _arm_disarm(self, arm: bool) -> None:
        await self.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, (1.0 if arm else 0.0,))
        if self._fields["armed"] == arm:
            return
        msg = await self._waiters.first(
            lambda m: m.get_type() == "HEARTBEAT" and self._fields["armed"] == arm, self.mode_confirm_timeout_s)
        if msg is None:
            raise LinkError(f"{'arm' if arm else 'disarm'} accepted but the HEARTBEAT does not show it after "
                            f"{self.mode_confirm_timeout_s:g} s")

    async def arm(self) -> None:
        """COMPONENT_ARM_DISARM 1, confirmed by the HEARTBEAT's armed flag."""
        await self._arm_disarm(True)

    async def disarm(self) -> None:
        """COMPONENT_ARM_DISARM 0, confirmed by the HEARTBEAT's armed flag."""
        await self._arm_disarm(False)

    async def takeoff(self, relative_alt_m: float) -> None:
        """MAV_CMD_NAV_TAKEOFF to relative_alt_m above home; returns when ACCEPTED (climb not awaited).

        ArduPilot (GUIDED, armed): param7 is the altitude above home. PX4: param7 is AMSL, so home
        AMSL (GLOBAL_POSITION_INT alt - relative_alt) + relative_alt_m; PX4 then flies AUTO.TAKEOFF and
        leaves OFFBOARD, so on PX4 the agent may rather climb with velocity setpoints in OFFBOARD.
        """
        if not math.isfinite(relative_alt_m) or relative_alt_m <= 0:
            raise ValueError(f"relative_alt_m must be a positive number, got {relative_alt_m}")
        nan = float("nan")
        if self.flavour == modes.PX4:
            if self.home_amsl_m is None:
                raise LinkError("PX4 take-off needs the home altitude: no GLOBAL_POSITION_INT yet")
            params = (nan, 0.0, 0.0, nan, nan, nan, self.home_amsl_m + relative_alt_m)
        else:
            params = (0.0, 0.0, 0.0, nan, 0.0, 0.0, float(relative_alt_m))
        await self.command(mavlink2.MAV_CMD_NAV_TAKEOFF, params)
