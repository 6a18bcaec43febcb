"""The lifecycle's link commands carried out on a VehicleLink: one coroutine, one-line errors."""

from __future__ import annotations

import asyncio

from shiner_uav.agent.actions import Command
from shiner_uav.agent.config import AgentConfig
from shiner_uav.link.base import LinkError, VehicleLink


async def execute(link: VehicleLink, cfg: AgentConfig, cmd: Command) -> str | None:
    """Run one lifecycle Command on `link`; None on success, else a one-line reason (any failure
    is a failed command, never a stuck lifecycle)."""
    try:
        rates = (cfg.telemetry.stream_rate_hz, cfg.telemetry.status_rate_hz)
        if cmd.name == "connect":
            await link.open()
            await link.wait_heartbeat(cfg.timeouts.connect_s)
            await link.request_streams(*rates)
        elif cmd.name in ("reconnect", "request_streams"):
            await link.request_streams(*rates)
        elif cmd.name == "take_control":
            await link.take_control()
        elif cmd.name == "arm":
            await link.arm()
        elif cmd.name == "disarm":
            await link.disarm()
        elif cmd.name == "takeoff":
            await link.takeoff(float(cmd.arg))  # type: ignore[arg-type]
        elif cmd.name == "set_mode":
            await link.set_mode(str(cmd.arg))
        else:  # pragma: no cover - the lifecycle only emits the names above
            return f"unknown command {cmd.name}"
    except asyncio.CancelledError:
        raise
    except Exception as exc:  # noqa: BLE001
        text = str(exc).splitlines()[0] if str(exc) else ""
        return text if isinstance(exc, LinkError) else f"{type(exc).__name__}: {text}".rstrip(": ")
    return None
