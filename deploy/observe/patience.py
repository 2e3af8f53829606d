"""When the monitor gives up (its --max-wait): a pure rule, time given as an argument.

It waits `max_wait` seconds from the latest of: the swarm's start, the last event it fired, and, while
the object is carried, the object's last progress (it moved, or the swarm's tree changed within
`max_wait` of its last move: the object waits while the tree re-forms). A transport that keeps going
is never cut off by the clock, however long it takes; once it is over the swarm has `max_wait` from
its last progress to settle. A tree that keeps changing while the object stands still (a route that
never settles) buys at most `max_wait` past the object's last move: the run then gives up, and says why.
"""

from __future__ import annotations

from dataclasses import dataclass

START, EVENT, PROGRESS = "the start", "the last event", "the object's last progress"


@dataclass
class Patience:
    max_wait: float  # [s]
    since: float | None = None  # [s, loop time] the clock's latest start; None: not started
    after: str = START  # what it counts from
    moved: float | None = None  # [s] the object's last move
    started: float | None = None  # [s] the swarm's start

    def start(self, now: float) -> None:
        self.since, self.after, self.started = now, START, now

    def event(self, now: float) -> None:
        """An event fired at `now`."""
        self._from(now, EVENT)

    def progress(self, at: float) -> None:
        """The carried object moved at `at`."""
        self.moved = at if self.moved is None else max(self.moved, at)
        self._from(at, PROGRESS)

    def tree_changed(self, at: float) -> None:
        """The tree changed under the carried object at `at`: progress while the object moved at most
        max_wait before (before it set off: while the swarm started at most max_wait before)."""
        last = self.moved if self.moved is not None else self.started
        if last is not None and at - last <= self.max_wait:
            self._from(at, PROGRESS)

    def _from(self, t: float, what: str) -> None:
        if self.since is not None and t > self.since:
            self.since, self.after = t, what

    def expired(self, now: float) -> bool:
        return self.since is not None and now - self.since > self.max_wait

    def reason(self) -> str:
        """What the give-up line says it waited from."""
        return f"{self.max_wait:g} s after {self.after}"
