"""Awaiting the first incoming item (a message or an event) that satisfies a predicate."""

from __future__ import annotations

import asyncio
from typing import Any, Callable

from shiner_uav.clock import Clock


class Waiters:
    """Futures waiting for an item, resolved by `offer`; timeouts run on the injected clock."""

    def __init__(self, clock: Clock) -> None:
        self.clock = clock
        self._pending: list[tuple[Callable[[Any], bool], asyncio.Future]] = []

    def __bool__(self) -> bool:
        return bool(self._pending)

    def offer(self, item: Any) -> None:
        """Hand `item` to every waiter whose predicate accepts it."""
        for predicate, fut in list(self._pending):
            if not fut.done() and predicate(item):
                fut.set_result(item)

    async def first(self, predicate: Callable[[Any], bool], timeout_s: float) -> Any | None:
        """The first item offered within timeout_s that satisfies predicate, else None."""
        fut: asyncio.Future = asyncio.get_running_loop().create_future()
        entry = (predicate, fut)
        self._pending.append(entry)
        sleeper = asyncio.ensure_future(self.clock.sleep(timeout_s))
        try:
            await asyncio.wait({fut, sleeper}, return_when=asyncio.FIRST_COMPLETED)
            return fut.result() if fut.done() and not fut.cancelled() else None
        finally:
            sleeper.cancel()
            if entry in self._pending:
                self._pending.remove(entry)

    def cancel_all(self) -> None:
        """Wake every waiter with a cancellation (the link is closing)."""
        for _, fut in self._pending:
            if not fut.done():
                fut.cancel()
        self._pending.clear()
