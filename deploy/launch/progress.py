"""The progress display of a Zenoh run: a rich live bar on a terminal, plain lines otherwise."""

from __future__ import annotations

import sys
import time
from typing import TYPE_CHECKING, Any, TextIO

if TYPE_CHECKING:
    from rich.progress import Progress as Bar
    from rich.progress import TaskID


class Progress:
    """Fed with run_swarm()'s notes: ('phase', {text}), ('agents_ready', ...), ('progress', status)."""

    def __init__(self, robots: int, stream: TextIO | None = None, *, live: bool | None = None) -> None:
        self.stream = stream or sys.stdout
        self.robots = robots
        self.live = self.stream.isatty() if live is None else live
        self._last_plain = float("-inf")
        self._last_line = ""
        self._bar: Bar | None = None
        self._settle: TaskID | None = None
        if self.live:
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            self._bar = Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[info]}"),
                TimeElapsedColumn(),
                console=Console(file=self.stream),
                transient=False,
            )
            self._start = self._bar.add_task("agents ready", total=None, info="")
            self._bar.start()

    def __call__(self, kind: str, data: dict[str, Any]) -> None:
        if self._bar is not None:
            self._live(self._bar, kind, data)
        else:
            self._plain(kind, data)

    def _live(self, bar: Bar, kind: str, data: dict[str, Any]) -> None:
        if kind == "phase":
            bar.console.print(f"[dim]{data['text']}[/]")
        elif kind == "agents_ready":
            bar.update(self._start, total=data["processes"], completed=data["ready"])
        elif kind == "started":
            bar.console.print(f"[dim]swarm started with {data['alive']} robots alive[/]")
        elif kind == "progress":
            if self._settle is None:
                self._settle = bar.add_task("robots settled", total=data["robots"], info="")
            cost = data["path_cost"]
            shown = "-" if cost is None else f"{cost:.3f}"
            info = f"round {data['round']}{_unresolved(data, '  ')}  path cost {shown}"
            bar.update(self._settle, total=data["robots"], completed=data["settled"], info=info)

    def _plain(self, kind: str, data: dict[str, Any]) -> None:
        out = self.stream
        if kind == "phase":
            print(data["text"], file=out, flush=True)
        elif kind == "started":
            print(f"swarm started with {data['alive']} robots alive", file=out, flush=True)
        elif kind == "agents_ready":
            self._throttled(f"agent processes ready: {data['ready']}/{data['processes']}")
        elif kind == "progress":
            if data["round"] < 0:  # not started yet: say who is there, not a round that is none
                self._throttled(f"waiting for the swarm: {data['alive']}/{data['robots']} robots alive")
                return
            cost = data["path_cost"]
            self._throttled(
                f"round {data['round']}: {data['settled']}/{data['robots']} robots settled"
                f"{_unresolved(data, ', ')}, path cost {'-' if cost is None else f'{cost:.3f}'}"
            )

    def _throttled(self, line: str) -> None:
        """A line at most every 2 s, and never the same line twice in a row (a log, not a ticker)."""
        now = time.monotonic()
        if line != self._last_line and now - self._last_plain >= 2.0:
            self._last_plain, self._last_line = now, line
            print(line, file=self.stream, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()
            self._bar = None


def _unresolved(status: dict[str, Any], sep: str) -> str:
    """The monitor's count of robots whose full report it lost (SwarmView.status), when there are any:
    what it holds of them may be older than what they computed, and they may hold the run back."""
    n = status.get("unresolved", 0)
    return f"{sep}{n} unresolved" if n else ""
