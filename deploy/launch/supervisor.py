"""Owning child processes: start them, learn when they are ready, and always end them.

Every child runs in its own process group (so a terminal's Ctrl-C reaches only the launcher, which
then ends them in order), gets a stdin pipe and --stdin-eof-exit (so that it ends even if the launcher
is SIGKILLed), and reports readiness by printing a line that starts with `ready` on stdout. Leaving
the Supervisor's `async with` block, normally or by an exception, a timeout or Ctrl-C, sends SIGTERM
to every group still running, then SIGKILL to those that have not exited after a grace period.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import socket
import sys
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, BinaryIO, Self

from sim_world.modes import open_private, private_dir, write_private

if TYPE_CHECKING:
    from deploy.launch.forks import ForkedProcess, ForkServer

TERM_GRACE = 5.0  # [s] between SIGTERM and SIGKILL
FAILURE_GRACE = 1.0  # [s] after a child failed to get ready, for its siblings to show whether they fail too
RESTARTS = 5  # a supervised child is started again at most this often within RESTART_WINDOW
RESTART_WINDOW = 60.0  # [s]


class LaunchError(RuntimeError):
    """A launcher cannot go on; its message is a line or two for the user, and exit_status its code."""

    exit_status = 1


class ChildFailed(LaunchError):
    """A child exited, or did not get ready in time: `<name> <why>: <its last log line> (log: <path>)`."""

    def __init__(self, child: Child, why: str, more: str = "") -> None:
        self.child = child
        self.why = why
        last = child.last_log_line()
        text = f"{child.name} {why}" + (f": {last}" if last else "")
        if child.log is not None:
            text += f" (log: {child.log})"
        super().__init__(text + (f"\n{more}" if more else ""))


@dataclass
class Child:
    name: str
    proc: asyncio.subprocess.Process | ForkedProcess  # started by exec, or by a fork server
    log: Path | None
    lines: asyncio.Queue[str | None] = field(default_factory=asyncio.Queue)  # stdout after ready; None: EOF
    ready_line: str = ""

    @property
    def pid(self) -> int:
        return self.proc.pid

    def last_log_line(self) -> str:
        """The last non-blank line of the child's log (a traceback's last line says what went wrong)."""
        if self.log is None or not self.log.exists():
            return ""
        with open(self.log, "rb") as f:
            f.seek(max(0, self.log.stat().st_size - 4096))
            lines = [ln.strip() for ln in f.read().decode(errors="replace").splitlines() if ln.strip()]
        return _printable(lines[-1])[:300] if lines else ""


class RestartBudget:
    """How often a supervised child may be started again: RESTARTS times within RESTART_WINDOW seconds.
    A child that keeps exiting is then given up on: what makes it exit will not go away by itself."""

    def __init__(self, restarts: int = RESTARTS, window: float = RESTART_WINDOW) -> None:
        self.restarts, self.window = restarts, window
        self.total = 0  # restarts ever spent (a restarted child's log is <name>.<total>)
        self._at: deque[float] = deque()

    def spend(self, now: float) -> bool:
        """One restart at time `now` [s, monotonic]; False: the budget is spent."""
        while self._at and now - self._at[0] > self.window:
            self._at.popleft()
        if len(self._at) >= self.restarts:
            return False
        self._at.append(now)
        self.total += 1
        return True

    def __str__(self) -> str:
        return f"{self.restarts} times in {self.window:g} s"


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nobody listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def ensure_bytecode() -> None:
    """Compile swarmpath's modules once, so that hundreds of children do not each compile them again
    (PYTHONDONTWRITEBYTECODE stops a child from caching what it compiled: time and memory in each)."""
    import compileall

    import agent
    import deploy
    import sim_world

    for pkg in (agent, deploy, sim_world):
        for where in pkg.__path__:
            compileall.compile_dir(where, quiet=2)


def python_argv(module: str, *args: str) -> list[str]:
    return [sys.executable, "-m", module, *args]


class Supervisor:
    """async with Supervisor(log_dir) as sup: child = await sup.start(name, argv) ..."""

    def __init__(self, log_dir: Path | None = None, *, on_line: Callable[[Child, str], None] | None = None):
        self.log_dir = log_dir
        self.children: list[Child] = []
        self.on_line = on_line
        self._tasks: list[asyncio.Task[Any]] = []  # stdout readers and ready waits: ended on the way out
        self.fork_servers: list[ForkServer] = []  # closed once every child has ended

    async def __aenter__(self) -> Self:
        if self.log_dir is not None:
            private_dir(self.log_dir)
            write_private(self.log_dir / "pids", "")
        return self

    async def __aexit__(self, *exc: object) -> None:
        await asyncio.shield(self.stop_all())

    async def spawn(
        self,
        name: str,
        argv: Sequence[str],
        *,
        env: dict[str, str] | None = None,
        via: ForkServer | None = None,
        pass_fds: Sequence[int] = (),
    ) -> Child:
        """Start a child without waiting for it to be ready: exec argv, or, `via` a fork server
        (deploy/launch/forks.py), fork it from there if the server runs argv (env: the server's)."""
        from deploy.launch.forks import forkable

        log = self.log_dir / f"{name}.log" if self.log_dir is not None else None
        with _open_log(log) as err:
            proc: asyncio.subprocess.Process | ForkedProcess
            if via is not None and env is None and forkable(argv):
                proc = await via.fork(argv, err)
            else:
                proc = await asyncio.create_subprocess_exec(
                    *argv,
                    stdin=asyncio.subprocess.PIPE,
                    stdout=asyncio.subprocess.PIPE,
                    stderr=err,
                    start_new_session=True,
                    env={**os.environ, **(env or {})},
                    pass_fds=pass_fds,
                )
        child = Child(name, proc, log)
        self.children.append(child)
        if self.log_dir is not None:  # what was started, for whoever must check that it ended
            _append(self.log_dir / "pids", f"{name} {proc.pid}\n")
        return child

    async def wait_ready(self, child: Child, timeout: float) -> str:
        """The child's ready line; ChildFailed if it exits or stays silent for `timeout` seconds."""
        assert child.proc.stdout is not None
        try:
            async with asyncio.timeout(timeout):
                while True:
                    raw = await child.proc.stdout.readline()
                    if not raw:
                        await child.proc.wait()
                        raise ChildFailed(
                            child, f"exited with status {child.proc.returncode} before it was ready"
                        )
                    line = raw.decode(errors="replace").rstrip("\n")
                    if line.startswith("ready"):
                        child.ready_line = line
                        break
        except TimeoutError:
            raise ChildFailed(
                child, f"was not ready after {timeout:g} s (a longer --ready-timeout gives it more time)"
            ) from None
        self._tasks.append(asyncio.create_task(self._read(child)))
        return child.ready_line

    async def wait_all_ready(
        self, children: Sequence[Child], timeout: float, on_ready: Callable[[int], None] | None = None
    ) -> None:
        """Until every child is ready (on_ready(k) as the k-th is). On the first failure, the others'
        waits end and one ChildFailed says which child, why, and how many others had failed too."""
        ready = 0

        async def one(child: Child) -> None:
            nonlocal ready
            await self.wait_ready(child, timeout)
            ready += 1
            if on_ready is not None:
                on_ready(ready)

        tasks = [asyncio.create_task(one(c)) for c in children]
        if not tasks:
            return
        try:
            done, pending = await asyncio.wait(tasks, return_when=asyncio.FIRST_EXCEPTION)
            if pending and any(not t.cancelled() and t.exception() is not None for t in done):
                # a moment for the others that fail for the same reason, to say how many they are
                done |= (await asyncio.wait(pending, timeout=FAILURE_GRACE))[0]
        finally:
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
        failed = [e for t in tasks if t in done and not t.cancelled() and (e := t.exception()) is not None]
        if failed:
            first = failed[0]
            if not isinstance(first, ChildFailed):  # a bug, not a child: let it show
                raise first
            n = len(failed) - 1
            more = f"{n} other {'process' if n == 1 else 'processes'} failed too" if n else ""
            raise ChildFailed(first.child, first.why, more) from None

    def ready_soon(self, child: Child, timeout: float) -> asyncio.Task[float]:
        """wait_ready as a task the supervisor owns (ended on the way out), its result the time
        (perf_counter) the ready line was read: read as it comes while the caller goes on."""

        async def ready_at() -> float:
            await self.wait_ready(child, timeout)
            return time.perf_counter()

        task = asyncio.create_task(ready_at())
        self._tasks.append(task)
        return task

    def watch_ready(self, child: Child, timeout: float) -> None:
        """wait_ready without waiting for it: the supervisor owns the wait and ends it on the way out. A
        child that fails to get ready is left to whoever watches the swarm (its robots stay missing)."""
        self._tasks.append(asyncio.create_task(self._wait_ready_quietly(child, timeout)))

    async def _wait_ready_quietly(self, child: Child, timeout: float) -> None:
        with contextlib.suppress(ChildFailed):
            await self.wait_ready(child, timeout)

    async def start(self, name: str, argv: Sequence[str], *, timeout: float = 60.0) -> Child:
        child = await self.spawn(name, argv)
        await self.wait_ready(child, timeout)
        return child

    async def _read(self, child: Child) -> None:
        assert child.proc.stdout is not None
        while raw := await child.proc.stdout.readline():
            line = raw.decode(errors="replace").rstrip("\n")
            if self.on_line is not None:
                self.on_line(child, line)
            child.lines.put_nowait(line)
        child.lines.put_nowait(None)  # end of output

    async def stop_all(self, grace: float = TERM_GRACE) -> None:
        """SIGTERM every child's process group, SIGKILL what is left after `grace` seconds, reap all."""
        await self.stop(self.children, grace)
        for server in self.fork_servers:
            server.close()
        while self._tasks:  # a ready wait that ends now starts a reader: end that one too
            tasks, self._tasks = self._tasks, []
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)

    async def stop(self, children: Sequence[Child], grace: float = TERM_GRACE) -> None:
        """End these children: SIGTERM to each process group, SIGKILL after `grace` seconds, reap."""
        running = [c for c in children if c.proc.returncode is None]
        for c in reversed(running):  # the last started (agents) first, the router last
            _signal_group(c.pid, signal.SIGTERM)
            if c.proc.stdin is not None:
                with contextlib.suppress(Exception):
                    c.proc.stdin.close()
        if running:
            try:
                async with asyncio.timeout(grace):
                    await asyncio.gather(*(c.proc.wait() for c in running))
            except TimeoutError:
                pass
        for c in children:
            if c.proc.returncode is None:
                _signal_group(c.pid, signal.SIGKILL)
        await asyncio.gather(*(c.proc.wait() for c in children))


def _open_log(path: Path | None) -> BinaryIO:
    return open_private(path) if path is not None else open(os.devnull, "wb")


def _append(path: Path, text: str) -> None:
    write_private(path, text, append=True)


def _printable(text: str) -> str:
    """A child's log line made safe for a terminal: control characters shown, not sent."""
    return "".join(ch if ch.isprintable() else repr(ch)[1:-1] for ch in text)


def _signal_group(pgid: int, sig: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pgid, sig)
