"""libmavsdk's own log lines (printed to stderr by default) sent to the "mavsdk" Python logger."""

from __future__ import annotations

import logging
from typing import Any

_log_routed = False


def route_mavsdk_log() -> None:
    """Subscribe once per process: every later MAVSDK instance logs through the "mavsdk" logger."""
    global _log_routed
    if _log_routed:
        return
    from mavsdk.logging import LogLevel, log_subscribe

    logger = logging.getLogger("mavsdk")
    levels = {LogLevel.DEBUG: logging.DEBUG, LogLevel.INFO: logging.INFO,
              LogLevel.WARN: logging.WARNING, LogLevel.ERROR: logging.ERROR}

    def forward(level: Any, message: str, file: str | None, line: int) -> bool:
        logger.log(levels.get(level, logging.INFO), "%s (%s:%s)", message, file, line)
        return True

    log_subscribe(forward)
    _log_routed = True
