"""The field test's ground station: the operator's session of `shiner-uav swarm`, inside the orchestrator.

The same code as the operator's command line, not a copy: `open_station` and `operator_security`
(shiner_uav.ground.session) open a GroundStation (shiner_uav.bus.endpoints) on the run's swarm,
signed with the operator key under --secure, and `send_command` (shiner_uav.ground.commands) sends
each command and waits for the answers, resending, exactly as `shiner-uav swarm go|hold|...` does.
Beside that it keeps every acknowledgement it hears on ``ack/*``, whatever command it answers
(the attack scenario proves no vehicle answered a command the operator never sent).
"""

from __future__ import annotations

import time
from typing import Any

from shiner_uav.bus.errors import WireError
from shiner_uav.bus.keyexpr import ACK, channel_wildcard, parse_key
from shiner_uav.bus.messages import decode_ack
from shiner_uav.field.operator import SendCommand

SOURCE = "the field test's running agents"


class FieldStation:
    """One GroundStation for a run; `acks_heard` collects every verified ack (sysid, cmd_id, kind, ...)."""

    def __init__(self, swarm: str, security: Any, zenoh_config: str | None, acks_heard: list[dict[str, Any]]) -> None:
        from shiner_uav.ground.session import open_station

        self.swarm = swarm
        self.station = open_station("zenoh", swarm, security, config_path=zenoh_config)
        self.acks_heard = acks_heard
        self.station.bus.listen(channel_wildcard(swarm, ACK), self._on_ack)

    def _on_ack(self, key: str, payload: bytes) -> None:
        try:
            ack = decode_ack(payload, parse_key(key, self.swarm).sysid)
        except WireError:
            return
        self.acks_heard.append({"t": time.time(), "sysid": ack.sysid, "cmd_id": ack.cmd_id, "kind": ack.kind,
                                "accepted": ack.accepted, "detail": ack.detail, "phase": ack.phase})

    async def send(self, d: SendCommand, timeout_s: float, resend_s: float) -> dict[str, Any]:
        """Send `d` as `shiner-uav swarm` would and wait for the answers: CommandOutcome.to_json()."""
        from shiner_uav.ground.commands import send_command

        outcome = await send_command(self.station, d.kind, list(d.expected), SOURCE, reference=d.reference,
                                     timeout_s=timeout_s, resend_s=resend_s)
        return outcome.to_json()

    def counters(self) -> dict[str, int]:
        return {**dict(getattr(self.station.bus, "counters", {})), **self.station.counters}

    def close(self) -> None:
        self.station.bus.close()
