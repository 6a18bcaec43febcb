"""What the orchestrator does beyond starting the processes: the operator's commands, MAVLink signing,
the attacker, the fault injections (a mixin of shiner_uav.field.orchestrator.Orchestrator).

Each method carries out one kind of the monitor's or the injector's decisions and feeds what
happened back to the monitor; the state they use (the supervisor, the run's files, the ground
station, the security of the run) is the orchestrator's.
"""

from __future__ import annotations

import asyncio
import time
from typing import Any

from shiner_uav.field.ground import FieldStation
from shiner_uav.field.injector import Fired
from shiner_uav.field.operator import SendCommand


class Operations:
    """The orchestrator's operations (see the module docstring); mixed into Orchestrator."""

    # everything used here (sc, opts, files, monitor, sup, res, state, result, agents, routers,
    # station, security, attacker, _note, _do, _spawn_router, ...) is the Orchestrator's

    def _spawn_task(self, coro: Any) -> None:
        task = asyncio.create_task(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _open_station(self) -> bool:
        """The ground station, once, before the first agent starts (its router, or its TLS peers, are up);
        False (the flight aborted) if it cannot be opened."""
        from shiner_uav.bus.base import BusError
        from shiner_uav.keys.keyring import KeyringError

        if self.station is not None or not self.files.operated:
            return True
        try:
            self.station = FieldStation(self.files.swarm, self.security.ground_security() if self.security else None,
                                        self.files.station_zenoh_config(), self.state.acks_heard)
        except (BusError, KeyringError) as exc:
            await self._do(self.monitor.operations_failed("ground station", f"ground station not opened: {exc}",
                                                          time.monotonic()))
            return False
        return True

    async def _send_command(self, d: SendCommand) -> None:
        from shiner_uav.bus.base import BusError

        assert self.station is not None
        op = self.sc.spec.operator
        sent = time.monotonic()
        self._note(f"operator: sending {d.kind} to sysid {', '.join(map(str, d.expected))} ({d.reason})")
        try:
            outcome = await self.station.send(d, op.timeout_s, op.resend_s)
        except (BusError, ValueError) as exc:
            await self._do(self.monitor.operations_failed("command", f"{d.kind} not sent: {exc}", time.monotonic()))
            return
        await self._do(self.monitor.command_done(d, sent, outcome, time.monotonic()))
        self._wake.set()

    async def _provision(self) -> None:
        assert self.security is not None
        ok, detail = await asyncio.to_thread(self.security.provision_all, self.files.gcs_connect)
        await self._do(self.monitor.signing_done(ok, detail, time.monotonic()))
        self._wake.set()

    async def _spawn_attacker(self) -> None:
        from shiner_uav.field.attack import attacker_argv

        spec = self.sc.spec
        assert spec.attack is not None
        duration = spec.attack.duration_s(spec, self.opts.steps)
        zenoh_cfg = str(self.opts.out / "zenoh-client.json5") if self.files.zenoh == "router" else None
        # no TLS profile for it: it has no certificate (with --tls it cannot even reach the swarm)
        argv = attacker_argv(self.opts.python, spec.attack, self.files.swarm, duration, self.opts.out / "attack.json",
                             zenoh_cfg, wait_s=spec.operator.go_after_s + spec.attack.takeoff_s)
        self.attacker = await self.sup.spawn("attacker", argv, log_path=self.opts.out / "attacker.log",
                                             stderr_path=self.opts.out / "attacker.stderr.log")
        self.res.add(self.attacker, "attacker")
        self._attack_end = time.monotonic() + duration
        self._note(f"attack: the hostile process starts beside the swarm for {duration:.0f} s "
                   f"(no key; {spec.attack.flood_rate_hz:g} flood messages/s)")

    async def _inject(self, fired: Fired) -> None:
        what = f"fault: {fired.action}" + (f" on vehicle {fired.sysid}" if fired.sysid else "") + (
            f" at step {fired.step}" if fired.step is not None else "")
        if fired.action == "agent_kill":
            child = self.agents.get(fired.sysid)
            if child is not None and child.returncode is None:
                self.monitor.agent_killed(fired.sysid)
                self.sup.kill(child)
                self.result.killed.append(fired.sysid)
                self._note(f"{what}: SIGKILLed agent {fired.sysid}")
            else:
                self._note(f"{what}: agent {fired.sysid} not running")
        elif fired.action == "set_mode":
            self._gcs(fired.sysid, f"{what}: a pilot switches vehicle {fired.sysid} to {fired.mode}",
                      mode=fired.mode, pilot=True)
        elif fired.action == "gcs_land":
            self.monitor.pilot_landed(fired.sysid, "a pilot landed it")
            self._gcs(fired.sysid, f"{what}: a pilot lands vehicle {fired.sysid}", pilot=True)
        elif fired.action == "router_kill":
            live = [r for r in self.routers if r.returncode is None]
            for router in live:
                self.sup.kill(router)
            self._note(f"{what}: SIGKILLed the Zenoh router" if live else f"{what}: no router running")
        elif fired.action == "router_start":
            await self._spawn_router()
            self._note(f"{what}: Zenoh router started again")
        self.result.injections.append(fired)

    def _gcs(self, sysid: int, text: str, mode: str = "", pilot: bool = False) -> None:
        """A ground-station command in a thread: NAV_LAND, or DO_SET_MODE `mode`."""
        from shiner_uav.field.gcs import command_land, command_mode

        connect = self.files.gcs_connect(sysid)
        key = self.security.mavlink_key(sysid) if self.security is not None else None
        self._note(text)

        async def send() -> None:
            if mode:
                ok = await asyncio.to_thread(command_mode, connect, sysid, self.opts.autopilot, mode, 10.0, key)
                self._note(f"GCS: DO_SET_MODE {mode} to vehicle {sysid} {'accepted' if ok else 'not accepted'}")
                return
            ok = await asyncio.to_thread(command_land, connect, sysid, 10.0, key)
            if ok:
                self.result.gcs_landed.append(sysid)
            if pilot:
                self._note(f"GCS: NAV_LAND to vehicle {sysid} {'accepted' if ok else 'not accepted'}")
            else:
                await self._do(self.monitor.gcs_done(sysid, ok))

        self._spawn_task(send())

    async def _attacker_done(self) -> None:
        """Let the hostile process finish its report (written when its duration is over), a little past at most."""
        if self.attacker is None or self.attacker.returncode is not None or self.monitor.abort_reason:
            return
        wait_s = max(0.0, self._attack_end - time.monotonic()) + 15.0
        self._note(f"attack: waiting up to {wait_s:.0f} s for the hostile process to write attack.json")
        try:
            await asyncio.wait_for(asyncio.shield(self.sup.wait(self.attacker)), wait_s)
        except asyncio.TimeoutError:
            self._note("attack: the hostile process did not finish; stopped")
