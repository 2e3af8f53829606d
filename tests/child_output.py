"""A child process's stdout, line by line, read on a thread: a test waits for the line it asserts."""

from __future__ import annotations

import queue
import subprocess
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Generic, TypeVar

T = TypeVar("T")


class ChildOutput(Generic[T]):
    """Each stdout line of `p`, parsed by `parse`, in `seen`; wait_for/wait_new wait with a deadline."""

    def __init__(
        self, p: subprocess.Popen, name: str, parse: Callable[[str], T], log: Path | None = None
    ) -> None:
        self.p, self.name, self.log = p, name, log
        self.seen: list[T] = []
        self.ended = False
        self._parse = parse
        self._q: queue.Queue[str | None] = queue.Queue()  # None: the child closed its stdout
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.p.stdout is not None
        for line in self.p.stdout:
            self._q.put(line.rstrip("\n"))
        self._q.put(None)

    def _take(self, timeout: float) -> bool:
        """Move the next line (if one comes within timeout) to seen; False if none came."""
        try:
            line = self._q.get(timeout=timeout) if timeout > 0 else self._q.get_nowait()
        except queue.Empty:
            return False
        if line is None:
            self.ended = True
            return False
        self.seen.append(self._parse(line))
        return True

    def pump(self) -> list[T]:
        """Every line so far, without waiting."""
        while self._take(0):
            pass
        return self.seen

    def wait_for(self, pred: Callable[[T], bool], timeout: float, what: str = "", *, new: bool = False) -> T:
        """The first line (already seen, or with new=True only from now on) that satisfies pred."""
        start = len(self.pump()) if new else 0
        for item in self.seen[start:]:
            if pred(item):
                return item
        deadline = time.monotonic() + timeout
        while not self.ended and (left := deadline - time.monotonic()) > 0:
            if self._take(left) and pred(self.seen[-1]):
                return self.seen[-1]
        why = "it closed its output" if self.ended else f"within {timeout:g} s"
        what = what or pred.__qualname__
        raise AssertionError(f"{self.name}: no {'new ' if new else ''}{what}: {why}; {self.tail()}")

    def wait_new(self, pred: Callable[[T], bool], timeout: float, what: str = "") -> T:
        return self.wait_for(pred, timeout, what, new=True)

    def wait_exit(self, timeout: float) -> int:
        """The child's exit status, once its every line is in seen."""
        rc = self.p.wait(timeout=timeout)
        deadline = time.monotonic() + timeout
        while not self.ended and (left := deadline - time.monotonic()) > 0:
            self._take(left)
        return rc

    def tail(self) -> str:
        err = (
            self.log.read_text(errors="replace")[-1500:] if self.log is not None and self.log.exists() else ""
        )
        return f"last lines {self.seen[-8:]}; exit {self.p.poll()}; stderr {err!r}"


def starts(prefix: str) -> Callable[[str], bool]:
    def pred(line: str) -> bool:
        return line.startswith(prefix)

    pred.__qualname__ = f"line starting {prefix!r}"  # what a failed wait names
    return pred
