"""What an observer holds of a packed process's reports: its robots' rows by position (Source), each
read as a robot's report (PackedReport) without building one per round, and the statistics a batch
reports once for all its rows."""

from __future__ import annotations

from typing import Any

import numpy as np

from agent.core.types import NodeReport, SafetyClass
from agent.protocol.report_batch import CLASS_CODES, ReportBatch
from agent.protocol.reports import Report, Stats

_CLASS_OF = tuple(SafetyClass(c) for c in CLASS_CODES)
_new = tuple.__new__  # NamedTuple._make without its Python-level call
# Report batches whose rows are read only when asked for, at most this many per source (and rows twice
# the source's width): then every row still to be read is read at once, and the batches go.
PENDING = 64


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
        self.nodes: list[NodeReport | None] = [None] * width  # as read from its newest row so far
        # A robot's newest row, if not read yet: in batch _pending[where] at position row_in. The rows
        # of a wave change round after round and are read a few times a second (the view's timeline,
        # the pictures, the result): one NodeReport built per row taken cost a monitor about as much
        # CPU as a packed process's own rounds.
        self._pending: list[ReportBatch] = []
        self._pending_rows = 0
        self._where = np.full(width, -1, dtype=np.int64)
        self._row_in = np.zeros(width, dtype=np.int64)
        self.plans: list[Any] = [None] * width  # the model's own reports where it has them (own_reports)
        self.entries: list[PackedReport | None] = [None] * width
        # rounds, changed and sense_version as Python lists, made when the judge first reads them after
        # a batch: it reads every robot's, and a Python list reads faster than numpy elements one by one
        self.lists: tuple[list[int], list[int], list[int | None]] | None = None

    def take(self, batch: ReportBatch, take: int) -> None:
        """The batch's first `take` rows are the newest of their robots (read when asked for)."""
        if len(self._pending) >= PENDING or self._pending_rows + take > 2 * len(self._where):
            self._read_all()
        self._pending_rows += take
        at = batch.ids[:take] - self.lo
        self._where[at] = len(self._pending)
        self._row_in[at] = np.arange(take, dtype=np.int64)
        self._pending.append(batch)

    def node(self, i: int) -> NodeReport | None:
        """The NodeReport of the robot at id - lo = i from its newest row (None if it has none). Its
        readers read many robots at a time: every row not read yet is read with it."""
        if self._where[i] >= 0:
            self._read_all()
        return self.nodes[i]

    def _read_all(self) -> None:
        at = np.flatnonzero(self._where >= 0)
        by_batch = np.argsort(self._where[at], kind="stable")
        at = at[by_batch]
        cut = np.flatnonzero(np.diff(self._where[at])) + 1
        nodes = self.nodes
        for part in np.split(at, cut) if len(at) else []:
            batch = self._pending[int(self._where[part[0]])]
            for i, node in zip(part.tolist(), _nodes_of(batch, self._row_in[part]), strict=True):
                nodes[i] = node
        self._where[:] = -1
        self._pending, self._pending_rows = [], 0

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
        node = self._src.node(self._at)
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


def _nodes_of(batch: ReportBatch, at: np.ndarray) -> list[NodeReport]:
    """The NodeReports of a batch's rows at positions `at`."""
    off, ids = batch.nbr_offsets, batch.nbr_ids
    a, b = off[at], off[at + 1]
    if 4 * len(at) >= len(batch.ids):
        nbrs = ids.tolist()
        lists = [tuple(nbrs[i:j]) for i, j in zip(a.tolist(), b.tolist(), strict=True)]
    else:  # a few rows of a big batch
        lists = [tuple(ids[i:j].tolist()) for i, j in zip(a.tolist(), b.tolist(), strict=True)]
    hops, nh, theta, cost = batch.hops[at], batch.next_hop[at], batch.theta_d[at], batch.cost[at]
    rnd = batch.round
    return [
        _new(NodeReport, (rid, rnd, _CLASS_OF[cls], gamma, theta_d, c, n, hp, nb, 0, False))
        for rid, cls, gamma, theta_d, c, n, hp, nb in zip(
            batch.ids[at].tolist(),
            batch.cls[at].tolist(),
            batch.gamma[at].tolist(),
            nullable(theta, np.isnan(theta)),
            nullable(cost, np.isnan(cost)),
            nullable(nh, nh < 0),
            nullable(hops, hops < 0),
            lists,
            strict=True,
        )
    ]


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
