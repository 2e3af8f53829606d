"""Processes a test starts by hand: each in its own process group, always ended, none left behind."""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import time
from collections.abc import Callable
from pathlib import Path


def wait_until(condition: Callable[[], object], timeout: float, *, every: float = 0.05) -> bool:
    """Until condition() holds (True) or `timeout` seconds have passed without it (False) [s]."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() >= deadline:
            return False
        time.sleep(every)
    return True


async def until(condition: Callable[[], object], timeout: float, *, every: float = 0.001) -> None:
    """Until condition() holds, looking again every `every` seconds; TimeoutError after `timeout` [s]."""
    async with asyncio.timeout(timeout):
        while not condition():
            await asyncio.sleep(every)


def alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/status") as f:
            return not any(line.startswith("State:") and "Z" in line.split()[1] for line in f)
    except OSError:
        return False


def assert_gone(pids: list[int], timeout: float = 10.0) -> None:
    wait_until(lambda: not any(alive(p) for p in pids), timeout, every=0.1)
    assert not [p for p in pids if alive(p)], "processes left behind"


def logged_pids(out: Path) -> list[int]:
    text = (out / "logs" / "pids").read_text()
    return [int(line.split()[1]) for line in text.splitlines() if line.strip()]


class Procs:
    """Processes a test starts by hand, each in its own process group, always ended."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.procs: list[subprocess.Popen] = []

    def start(self, name: str, argv: list[str], *, wait_ready: bool = True, timeout: float = 60.0):
        with open(self.log_dir / f"{name}.log", "wb") as log:
            p = subprocess.Popen(
                argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=log, start_new_session=True
            )
        self.procs.append(p)
        if wait_ready:
            t_end = time.monotonic() + timeout
            line = b""
            while not line.startswith(b"ready"):
                line = p.stdout.readline()
                if not line and p.poll() is not None:
                    raise AssertionError(f"{name} exited: {(self.log_dir / f'{name}.log').read_text()}")
                assert time.monotonic() < t_end, f"{name} not ready"
        return p

    def close(self) -> None:
        for p in reversed(self.procs):
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in self.procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
            for f in (p.stdin, p.stdout):
                if f is not None:
                    f.close()
        assert_gone([p.pid for p in self.procs])
