"""Process lifecycle shared by every swarmpath service: how a process learns that it should stop."""

from __future__ import annotations

import argparse
import asyncio
import atexit
import contextlib
import gc
import os
import signal
import sys
from collections.abc import Coroutine
from typing import Any, NoReturn, TypeVar

T = TypeVar("T")


def run_event_loop(main: Coroutine[Any, Any, T]) -> T:
    """asyncio.run, on uvloop where it is installed: agents spend less CPU per round on it. (The monitor
    stays on asyncio's loop: uvloop did not lower its CPU use.)"""
    try:
        import uvloop
    except ImportError:
        return asyncio.run(main)
    return uvloop.run(main)


def starting_garbage_collector() -> None:
    """Until the service is ready (settle_garbage_collector), the collector looks at young objects
    rarely: start-up builds what lives through the run (an agent's reading and node per robot, the
    monitor's world and view), and the default thresholds traversed it again and again
    (docs/performance.md)."""
    gc.set_threshold(100_000, 20, 100)


def settle_garbage_collector() -> None:
    """Start-up built nearly every object that lives through the run. Once running, a service makes
    little cyclic garbage (an agent a few hundred objects a run), yet the collector kept traversing
    young messages and, now and then, everything: freeze what exists and look at young objects rarely."""
    gc.collect()
    gc.freeze()
    gc.set_threshold(20_000, 10, 10)


def exit_now(status: int) -> NoReturn:
    """End a service's process with `status` once its main has returned: the atexit handlers run and
    the standard streams are flushed, but the interpreter does not free the run's objects one by one
    (most of a second for the monitor or the world of 100,000 robots, on the launcher's way to its
    result; the system takes the memory back at once). For `python -m` entry points only: a caller
    in the same process (a test) calls main() and goes on."""
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):  # a closed or broken pipe: nothing left to say there
            stream.flush()
    os._exit(status)


def add_stdin_eof_exit_arg(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--stdin-eof-exit",
        action="store_true",
        help="exit when stdin is closed (launchers pass it, so that no child outlives them)",
    )


def stop_event(*, stdin_eof_exit: bool = False) -> asyncio.Event:
    """An event set on SIGTERM or SIGINT, and (optionally) when stdin reaches end of file.

    Launchers give each child a stdin pipe and pass --stdin-eof-exit: if the launcher dies, even by
    SIGKILL, the pipe closes and the child ends instead of living on as an orphan.
    """
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    if stdin_eof_exit:

        def on_stdin() -> None:
            try:
                data = os.read(0, 4096)
            except OSError:
                data = b""
            if not data:
                loop.remove_reader(0)
                stop.set()

        loop.add_reader(0, on_stdin)
    return stop


async def unless_stopped(work: Coroutine[Any, Any, T], stop: asyncio.Event) -> T | None:
    """work's result, or None if `stop` is set first; work is then cancelled and awaited. A process
    still waiting for a world that went away with its launcher ends with it, not at the wait's
    timeout."""
    task = asyncio.ensure_future(work)
    stopper = asyncio.ensure_future(stop.wait())
    try:
        await asyncio.wait((task, stopper), return_when=asyncio.FIRST_COMPLETED)
    finally:
        for t in (task, stopper):
            if not t.done():
                t.cancel()
        await asyncio.gather(task, stopper, return_exceptions=True)
    return None if task.cancelled() else task.result()
