"""The remote batch runs a packed process knows of (their batch tokens seen), and the source each
remote robot speaks through: ~lo (a negative id) for a robot of the announced run lo..hi, the robot's
own id for a robot alone (run and robot ids never collide in the synchronizer).

`source_of` is the rule robot by robot; `sources` and `alone` apply it to a whole array at once: a
packed process of 50,000 robots can hear as many of another process's, and asks while it starts at
every wake (tests/test_packed_runs.py holds the arrays to the rule).

The robots of a run whose token went (its process died or was cut off) are absent, not alone: nobody
speaks for them until a token of their own (alive/<id>) or a batch token covers them again. Taken
for robots alone, they cost a survivor a subscription each and a signed cert for each of its robots
that hears one, every round (at 100,000 robots, seconds of CPU: docs/performance.md)."""

from __future__ import annotations

import bisect

import numpy as np

from agent.core.columns import Bools, Ints


class RemoteRuns:
    """The announced remote runs: lo -> hi."""

    def __init__(self) -> None:
        self.his: dict[int, int] = {}  # lo -> hi of each remote run with a batch token
        self._los: list[int] = []  # sorted keys of his
        self._arrays: tuple[Ints, Ints] | None = None  # los and their his, made when first asked
        self._gone: dict[int, int] = {}  # lo -> hi of each run whose token went

    def told(self, lo: int, hi: int, present: bool) -> None:
        """Run lo..hi's batch token appeared (present) or went."""
        if present:
            self.his[lo] = hi
        elif self.his.pop(lo, None) is not None:
            self._gone[lo] = hi
        self._los = sorted(self.his)
        self._arrays = None

    def source_of(self, j: int) -> int:
        """The source robot j speaks through."""
        k = bisect.bisect_right(self._los, j) - 1
        if k >= 0 and j <= self.his[self._los[k]]:
            return ~self._los[k]
        return j

    def sources(self, ids: Ints) -> Ints:
        """source_of of every robot of `ids`."""
        if not self._los or not len(ids):
            return ids.copy()
        los, his = self._runs()
        k = np.searchsorted(los, ids, side="right") - 1
        inside = (k >= 0) & (ids <= his[np.maximum(k, 0)])
        return np.where(inside, ~los[np.maximum(k, 0)], ids)

    def alone(self, ids: Ints) -> Ints:
        """The robots of `ids` in no announced run (their source is themselves), in their order."""
        return ids[self.sources(ids) == ids]

    def was_gone(self, j: int) -> bool:
        """Is robot j in a run whose token went?"""
        return any(lo <= j <= hi for lo, hi in self._gone.items())

    def absent(self, ids: Ints, alive: set[int]) -> Bools:
        """Per robot of `ids`: in a run that went, in no announced run, and without a token of its own
        (`alive`)."""
        out = np.zeros(len(ids), bool)
        for lo, hi in self._gone.items():
            out |= (ids >= lo) & (ids <= hi)
        if out.any():
            out &= self.sources(ids) == ids
            if alive:
                out &= ~np.isin(ids, np.fromiter(alive, np.int64, len(alive)))
        return out

    def _runs(self) -> tuple[Ints, Ints]:
        if self._arrays is None:
            los = np.array(self._los, np.int64)
            self._arrays = (los, np.array([self.his[lo] for lo in self._los], np.int64))
        return self._arrays
