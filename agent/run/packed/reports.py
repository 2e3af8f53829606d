"""A packed process's reports: every robot's, as one columnar report batch per round
(agent/protocol/report_batch.py), with the full form now and then and the quiet rounds the monitor counts."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from agent.core.columns import Bools, Codes, Floats, Ints
from agent.core.models import PlanReport
from agent.core.types import NodeReport
from agent.interfaces import Run
from agent.protocol.report_batch import Plan, ReportBatcher
from agent.protocol.reports import ChangeRound, Stats, encode_report

if TYPE_CHECKING:  # the loop makes its reporter
    from agent.run.packed.loop import Packed

# [s] An unchanged packed process reports at most this often, and in full at most this often: its
# rounds can be milliseconds, and its observers need the rounds only to see it stay quiet.
REPORT_GAP, FULL_GAP = 0.05, 1.0


class ReportRows(NamedTuple):
    """A round's report columns of every hosted robot, by position (agent/protocol/report_batch.py)."""

    cls: Codes
    gamma: Floats
    theta_d: Floats
    cost: Floats  # of a model with its own report form: the best, as its report's node_report
    next_hop: Ints
    hops: Ints
    seq: Ints
    request: Bools
    plan: Plan | None  # the columns of the model's own report form (agent/core/models.py ReportForm)


class Reporter:
    """The hosted robots' reports: one report batch per run and round (agent/protocol/report_batch.py), and
    a full report every round for a robot alone between gaps of the process's ids."""

    def __init__(self, agents: Packed[Any, Any, Any]) -> None:
        self.agents = agents
        every, full = agents.config.report_every, agents.config.full_every
        # A batch of changes waits config.change_gap after the one before: while the wave passes every
        # round changes rows, and a fast swarm's batch each round (rounds of a few milliseconds) kept
        # the router and the monitor busy on the cores the rounds need. The batch after the wait
        # carries every row that changed meanwhile.
        self._batchers = {
            run: ReportBatcher(
                *run,
                report_every=every,
                full_every=full,
                report_gap=REPORT_GAP,
                full_gap=FULL_GAP,
                change_gap=agents.config.change_gap,
                form=agents.model.report_form,
            )
            for run in agents._runs
        }
        self._changes: dict[int, ChangeRound] = {}  # of lone robots
        self._versions: Ints = np.zeros(0, np.int64)
        self._versions_of: Ints | None = None  # the ids _versions is for
        self.stale = True  # readings changed: versions to be looked up again
        self._seen: tuple[Ints, Ints, Ints, Ints] | None = (
            None  # ids, offsets, lists, versions of the last round
        )
        self._lists: dict[Run, tuple[Ints, Ints]] = {}  # a run's offsets and lists, while _seen's hold

    def _sense_versions(self, ids: Ints) -> Ints:
        if self.stale or self._versions_of is None or not np.array_equal(self._versions_of, ids):
            versions = self.agents.sensors.versions
            self._versions = np.array([versions.get(rid, -1) for rid in ids.tolist()], np.int64)
            self._versions_of, self.stale = ids, False
        return self._versions

    def report(
        self,
        rnd: int,
        cols: ReportRows,
        single: Callable[[int], NodeReport | PlanReport],
        now: float,
        late: Bools | None = None,
    ) -> None:
        """Round rnd's report batches of `cols`; `single(k)` is robot k's own report (a robot alone);
        `late`: rows that count as changed this round whatever they say (agent/run/packed/late.py)."""
        a = self.agents
        nodes = a.nodes
        ids, off = nodes.ids, nodes.off
        versions = self._sense_versions(ids)
        stats = a.statistics()
        # The batch core's touched rows (agent/core/columns.py Hosted) are all that may differ from the
        # last round's, for the batchers, while the robots, their lists and versions are those of then
        # (the same arrays: the core and _sense_versions make new ones when they change).
        seen = (ids, off, nodes.nbr, versions)
        same = self._seen is not None and all(x is y for x, y in zip(seen, self._seen, strict=True))
        touched, self._seen = nodes.touched if same else None, seen
        if not same:
            self._lists = {}
        for run, batcher in self._batchers.items():
            lo, hi = int(np.searchsorted(ids, run[0])), int(np.searchsorted(ids, run[1], side="right"))
            rows = slice(lo, hi)
            lists = self._lists.get(run)
            if lists is None:
                lists = self._lists[run] = (off[lo : hi + 1] - off[lo], nodes.nbr[off[lo] : off[hi]])
            mine = None
            if touched is not None:
                a0, b0 = np.searchsorted(touched, (lo, hi))
                mine = touched[a0:b0] - lo
            payload = batcher.encode(
                rnd, ids[rows], cols.cls[rows], cols.gamma[rows], cols.theta_d[rows], cols.cost[rows],
                cols.next_hop[rows], cols.hops[rows], cols.seq[rows], cols.request[rows],
                *lists, versions[rows], stats, now,
                None if cols.plan is None else tuple(c[rows] for c in cols.plan),
                late=None if late is None else late[rows], touched=mine,
            )  # fmt: skip
            if payload is not None:
                a.net.publish_report(run, payload)
        for rid in a._singles:
            try:
                k = nodes.position(rid)
            except KeyError:
                continue
            report = single(k)
            change = self._changes.get(rid)
            if change is None:
                change = self._changes[rid] = ChangeRound()
            version = int(versions[k])
            payload = encode_report(
                report,
                changed=change.see(report, late=late is not None and bool(late[k])),
                sense_version=None if version < 0 else version,
                stats=stats if not self._batchers and rid == a._singles[0] else _NO_STATS,
            )
            a.net.publish_report((rid, rid), payload)


_NO_STATS = Stats(0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, None, None)  # the process's are in its batches
