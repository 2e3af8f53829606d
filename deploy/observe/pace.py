"""How fast an observer lets a source's rounds run: a forged report cannot put a robot (or a packed
process) a billion rounds ahead, where every honest report would look old and no group could settle.

A source is a robot that reports alone or a packed process (its report batches). Its report is taken
only if its round is at most ROUND_WINDOW past the source's last taken round plus MAX_ROUND_RATE rounds
a second since then; a source's first report is measured so from the highest round the observer has
taken of any source (a robot that joins late joins at its neighbours' round). A monitor that starts
the swarm measures the first one from round 0 at the start (`seed`); an observer that joins a running
swarm takes its first report as it comes (it has nothing to measure it by).

Honest rounds stay far inside: a round waits for every neighbour's message of the round before, and a
swarm over Zenoh runs hundreds of rounds a second at most (docs/performance.md). What it does not stop
is a liar that moves its rounds and its `changed` round ahead within the pace: it can delay the
judgement of convergence that way (as an honest robot whose route keeps changing would), never the
robots' tree, which reports do not touch (docs/security.md, "Reports").
"""

from __future__ import annotations

from collections.abc import Hashable

ROUND_WINDOW = 1000  # rounds a source may be ahead of its pace at once
MAX_ROUND_RATE = 10_000.0  # [rounds/s] the fastest a source's rounds may run on the observer's clock


class RoundPace:
    """The rounds taken per source, and whether a new one keeps the pace. Pure: `now` is the caller's."""

    def __init__(self, window: int = ROUND_WINDOW, rate: float = MAX_ROUND_RATE) -> None:
        self.window, self.rate = window, rate
        self._last: dict[Hashable, tuple[int, float]] = {}  # source -> (its highest round taken, when)
        self._top: tuple[int, float] | None = None  # the highest round taken of any source, and when

    def admits(self, source: Hashable, rnd: int, now: float) -> bool:
        base = self._last.get(source, self._top)
        if base is None:
            return True
        r0, t0 = base
        return rnd <= r0 + self.window + self.rate * max(0.0, now - t0)

    def took(self, source: Hashable, rnd: int, now: float) -> None:
        held = self._last.get(source)
        if held is None or rnd > held[0]:
            self._last[source] = (rnd, now)
        if self._top is None or rnd > self._top[0]:
            self._top = (rnd, now)

    def seed(self, rnd: int, now: float) -> None:
        """Every source was at most at round rnd at time now: a monitor that starts the swarm seeds
        round 0, and then no first report is taken as it comes."""
        if self._top is None:
            self._top = (rnd, now)

    def forget(self, source: Hashable) -> None:
        """Another agent speaks for this source now (a rogue's liar): its rounds are its own."""
        self._last.pop(source, None)
