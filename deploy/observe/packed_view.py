"""What an observer holds of a packed process's reports: its robots' rows by position (Source), each
read as a robot's report (PackedReport) without building one per round, and the statistics a batch
reports once for all its rows."""

from __future__ import annotations

from typing import Any

import numpy as np

from agent.core.types import NodeReport
from agent.protocol.reports import Report, Stats


class Source:
    """What an observer holds of one packed process's report batches (reports/<lo>-<hi>), as columns
    indexed by id - lo: the judge reads round, changed and sense_version here through PackedReport."""

    def __init__(self, lo: int, hi: int) -> None:
        width = hi - lo + 1
        self.lo = lo
        self.round: int | None = None  # of the latest batch taken
        self.stats: Stats | None = None  # the process's totals in it
        self.rounds = np.zeros(width, dtype=np.int64)
        self.changed = np.zeros(width, dtype=np.int64)
        self.sense_version = np.full(width, -1, dtype=np.int64)
        self.reachable = np.zeros(width, dtype=np.bool_)  # its node has a cost
        # A robot whose row this view may have missed (it lost a batch, or joined after the last full
        # one): its round stays where it was until a row of it comes.
        self.unresolved = np.zeros(width, dtype=np.bool_)
        self.nodes: list[NodeReport | None] = [None] * width
        self.plans: list[Any] = [None] * width  # the model's own reports where it has them (own_reports)
        self.entries: list[PackedReport | None] = [None] * width
        # rounds, changed and sense_version as Python lists, made when the judge first reads them after
        # a batch: it reads every robot's, and a Python list reads faster than numpy elements one by one
        self.lists: tuple[list[int], list[int], list[int | None]] | None = None

    def read(self) -> tuple[list[int], list[int], list[int | None]]:
        if self.lists is None:
            self.lists = (
                self.rounds.tolist(),
                self.changed.tolist(),
                nullable(self.sense_version, self.sense_version < 0),
            )
        return self.lists


class PackedReport:
    """A robot's latest report from its process's report batches: Report's fields, read from the
    source's columns, so that one batch moves every hosted robot's round with one numpy assignment."""

    __slots__ = ("_at", "_src", "id")

    def __init__(self, src: Source, rid: int) -> None:
        self.id = rid
        self._src = src
        self._at = rid - src.lo

    @property
    def round(self) -> int:
        lists = self._src.lists or self._src.read()
        return lists[0][self._at]

    @property
    def changed(self) -> int:
        lists = self._src.lists or self._src.read()
        return lists[1][self._at]

    @property
    def sense_version(self) -> int | None:
        lists = self._src.lists or self._src.read()
        return lists[2][self._at]

    @property
    def stats(self) -> Stats:
        stats = self._src.stats
        assert stats is not None  # set with the batch that brought the robot's first row
        return stats

    @property
    def node(self) -> NodeReport:
        node = self._src.nodes[self._at]
        assert node is not None  # likewise
        return node

    @property
    def plan(self) -> Any:
        return self._src.plans[self._at]

    def unresolve(self) -> None:
        """What the view holds of this robot is not to be judged by until its next row."""
        self._src.unresolved[self._at] = True

    @property
    def source(self) -> object:
        """The process it came from: its stats are the process's, to be counted once."""
        return self._src


def nullable(col: np.ndarray, missing: np.ndarray) -> list[Any]:
    """col as Python numbers, None where `missing`."""
    out = col.astype(object)
    out[missing] = None
    return list(out.tolist())


def stats_once(reps: list[Report | PackedReport]) -> list[Stats]:
    """The stats of these reports, a packed process's totals once however many of its robots are here."""
    seen: set[int] = set()
    out = []
    for r in reps:
        if type(r) is PackedReport:
            if id(r.source) in seen:
                continue
            seen.add(id(r.source))
        out.append(r.stats)
    return out
