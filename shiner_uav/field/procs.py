"""Child processes of the field test, and the guarantee that none outlives the orchestrator.

Every child runs in its own session (process group) so a stop reaches its
own children too, and with PR_SET_PDEATHSIG = SIGKILL so the kernel kills it
if the orchestrator itself dies without cleaning up (even on SIGKILL). A
normal stop is SIGTERM to the group, then SIGKILL after a grace period;
`kill_all_now` (atexit, second Ctrl-C) is SIGKILL to every group at once.
"""

from __future__ import annotations

import asyncio
import atexit
import ctypes
import ctypes.util
import os
import signal
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Callable, Sequence

_PR_SET_PDEATHSIG = 1
_libc = None


def _die_with_parent() -> None:  # runs in the child between fork and exec
    if _libc is not None:
        _libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        if os.getppid() == 1:  # the parent died before prctl took effect
            os._exit(1)


def _child_setup(nice: int) -> Callable[[], None]:
    def setup() -> None:
        _die_with_parent()
        if nice:
            os.nice(nice)
    return setup


if sys.platform.startswith("linux"):
    try:
        _libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    except OSError:  # pragma: no cover - no libc: rely on the process groups alone
        _libc = None


LineSink = Callable[[str], None]


@dataclass
class Child:
    """One started process: its name, the asyncio process, its own log, and how it ended."""

    name: str
    argv: list[str]
    proc: asyncio.subprocess.Process
    log: IO[str] | None = None
    stopping: bool = False  # the orchestrator asked it to stop (its exit is expected)
    killed: bool = False  # the orchestrator SIGKILLed it on purpose (a fault injection)
    readers: list[asyncio.Task[None]] = field(default_factory=list)

    @property
    def pid(self) -> int:
        return self.proc.pid

    @property
    def returncode(self) -> int | None:
        return self.proc.returncode


class Supervisor:
    """Starts child processes and stops all of them, whatever happens to the orchestrator."""

    def __init__(self, grace_s: float = 5.0) -> None:
        self.grace_s = grace_s
        self.children: list[Child] = []
        atexit.register(self.kill_all_now)

    async def spawn(
        self,
        name: str,
        argv: Sequence[str],
        *,
        log_path: Path | None = None,
        stderr_path: Path | None = None,
        on_line: LineSink | None = None,
        env: dict[str, str] | None = None,
        cwd: Path | None = None,
        nice: int = 0,
    ) -> Child:
        """Start argv in its own process group (niceness raised by `nice`); stdout lines go to log_path and on_line."""
        stderr = open(stderr_path, "wb") if stderr_path else asyncio.subprocess.DEVNULL
        try:
            proc = await asyncio.create_subprocess_exec(
                *argv,
                stdin=asyncio.subprocess.DEVNULL,
                stdout=asyncio.subprocess.PIPE,
                stderr=stderr,
                start_new_session=True,
                preexec_fn=_child_setup(nice),
                env=env,
                cwd=cwd,
                limit=1 << 22,
            )
        finally:
            if stderr_path:
                stderr.close()  # type: ignore[union-attr]
        child = Child(name=name, argv=list(argv), proc=proc,
                      log=open(log_path, "w", buffering=1) if log_path else None)
        self.children.append(child)
        child.readers.append(asyncio.create_task(self._pump(child, on_line)))
        return child

    async def _pump(self, child: Child, on_line: LineSink | None) -> None:
        assert child.proc.stdout is not None
        while True:
            try:
                raw = await child.proc.stdout.readline()
            except (ValueError, asyncio.LimitOverrunError):  # an absurdly long line: skip it
                continue
            if not raw:
                break
            line = raw.decode("utf-8", "replace").rstrip("\n")
            if child.log is not None:
                child.log.write(line + "\n")
            if on_line is not None:
                on_line(line)

    async def wait(self, child: Child) -> int:
        """Wait for the child to exit and its output to be read; its exit status."""
        code = await child.proc.wait()
        for task in child.readers:
            await task
        if child.log is not None:
            child.log.close()
            child.log = None
        return code

    def signal_group(self, child: Child, sig: int) -> None:
        """Send sig to the child's whole process group (quietly, if it is gone)."""
        if child.proc.returncode is not None:
            return
        try:
            os.killpg(child.proc.pid, sig)
        except (ProcessLookupError, PermissionError):
            pass

    async def stop(self, child: Child, grace_s: float | None = None) -> int:
        """SIGTERM the child's group, SIGKILL after the grace period; its exit status."""
        child.stopping = True
        self.signal_group(child, signal.SIGTERM)
        try:
            return await asyncio.wait_for(asyncio.shield(self.wait(child)), grace_s or self.grace_s)
        except asyncio.TimeoutError:
            self.signal_group(child, signal.SIGKILL)
            return await self.wait(child)

    def kill(self, child: Child) -> None:
        """SIGKILL the child's group on purpose (fault injection)."""
        child.killed = True
        child.stopping = True
        self.signal_group(child, signal.SIGKILL)

    async def stop_all(self, names: Callable[[Child], bool] = lambda c: True,
                       grace_s: float | None = None) -> None:
        """Stop every running child that `names` selects, all at once."""
        chosen = [c for c in self.children if names(c)]
        await asyncio.gather(*(self.stop(c, grace_s) for c in chosen))

    def running(self) -> list[Child]:
        return [c for c in self.children if c.proc.returncode is None]

    def kill_all_now(self) -> None:
        """SIGKILL every child's group immediately (atexit, a second Ctrl-C)."""
        for child in self.children:
            if child.proc.returncode is None:
                try:
                    os.killpg(child.proc.pid, signal.SIGKILL)
                except (ProcessLookupError, PermissionError):
                    pass

    def close(self) -> None:
        """Kill what is left and stop watching at exit."""
        self.kill_all_now()
        atexit.unregister(self.kill_all_now)
