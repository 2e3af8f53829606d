"""How a swept robot's report travels (its model's `report_form`): per heading bin, where one cost per
robot would say too little.

A robot's own report (agent/protocol/reports.py) is version 3: version 2's array whose node part holds
the bins' costs, next states and hops; a report batch (agent/protocol/report_batch.py) is version 2:
version 1's map with four more columns of BINS entries a row (`Bins`). The common columns (`c`, `nh`,
`hp`) are the best bin's, as SweptReport.node_report gives them, so an observer that draws one cost per
robot reads any version. docs/protocol.md, "Reports", has both formats.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np

from agent.core.columns import Floats, Ints
from agent.core.fields import MessageError
from agent.core.limits import MAX_ROBOTS
from agent.core.models import ReportHead
from agent.core.swept.node import SweptReport
from agent.core.swept.place import BINS
from agent.core.types import SafetyClass

_CLASSES = {c.value: c for c in SafetyClass}


class Bins(NamedTuple):
    """The per-bin columns of a swept report batch, each (rows, BINS), in SweptReports.columns' order."""

    cost: Floats  # NaN: no route at that bin
    next_id: Ints  # the next state's robot, -1: none (no route, or the goal)
    next_bin: Ints  # its bin, -1: none
    hops: Ints  # -1: no route


def _finite(x: Any) -> bool:
    return (type(x) is float or type(x) is int) and math.isfinite(x)


def _natural(x: Any) -> bool:
    return type(x) is int and x >= 0


class SweptReports:
    """The swept model's report form (agent/core/models.py ReportForm)."""

    report_type = SweptReport
    version = 3  # of a robot's own report
    batch_version = 2  # of a report batch
    # payload key, little-endian wire dtype, entries per row: cost, next robot, next bin, hops
    columns = (("sc", "<f8", BINS), ("sn", "<i4", BINS), ("sk", "<i1", BINS), ("sh", "<i4", BINS))

    def node_part(self, rid: int, rnd: int, part: tuple[Any, ...]) -> SweptReport:
        """The node part of a full report (cls .. neighbors), validated: BINS costs (finite, >= 0, or
        nil), next states ([robot, bin] or nil) and hop counts (natural or nil), nil together."""
        cls, gamma, theta_d, costs, nxt, hops, nbrs = part
        if type(cls) is not str or cls not in _CLASSES:
            raise MessageError(f"report: unknown class {cls!r}")
        if not (_finite(gamma) and (theta_d is None or _finite(theta_d))):
            raise MessageError("report: gamma or theta_d is not a finite number")
        if not (type(costs) is tuple and type(nxt) is tuple and type(hops) is tuple) or not (
            len(costs) == len(nxt) == len(hops) == BINS
        ):
            raise MessageError(f"report: costs, next and hops are not {BINS} bins each")
        for c, n, h in zip(costs, nxt, hops, strict=True):
            if c is None:
                if n is not None or h is not None:
                    raise MessageError("report: next or hops on a bin without a cost")
                continue
            if not (_finite(c) and c >= 0 and type(h) is int and h >= 0):
                raise MessageError("report: a bin's cost or hops is out of range")
            if n is not None and not (
                type(n) is tuple and len(n) == 2 and _natural(n[0]) and _natural(n[1]) and n[1] < BINS
                and n[0] < MAX_ROBOTS
            ):  # fmt: skip
                raise MessageError("report: a bin's next is not [robot, bin]")
        if type(nbrs) is not tuple or not all(_natural(i) for i in nbrs):
            raise MessageError("report: nbrs is not an array of robot ids")
        return SweptReport(
            rid,
            rnd,
            _CLASSES[cls],
            float(gamma),
            None if theta_d is None else float(theta_d),
            tuple(None if c is None else float(c) for c in costs),
            nxt,
            hops,
            nbrs,
        )

    def check_columns(self, cols: Mapping[str, np.ndarray]) -> None:
        """Raises MessageError unless every routed bin has a finite cost >= 0, hops >= 0 and a next
        state or none (the goal's), and every unrouted bin has neither."""
        bins = Bins(cols["sc"], cols["sn"], cols["sk"], cols["sh"])
        routed = ~np.isnan(bins.cost)
        if np.any(np.isinf(bins.cost) | (bins.cost < 0)):
            raise MessageError("report batch: a bin's cost is not a finite number >= 0")
        nxt_ok = np.where(bins.next_id < 0, (bins.next_id == -1) & (bins.next_bin == -1),
                          (bins.next_bin >= 0) & (bins.next_bin < BINS))  # fmt: skip
        if not np.all(nxt_ok & np.where(routed, bins.hops >= 0, (bins.hops == -1) & (bins.next_id == -1))):
            raise MessageError("report batch: a bin's next state or hops out of range")

    def reports(self, heads: Sequence[ReportHead], cols: Sequence[np.ndarray]) -> list[SweptReport]:
        """The SweptReports of a batch's rows (seq and request are not in a report batch: 0 and False,
        as in the NodeReports an observer builds of its rows)."""
        out = []
        for k, (rid, rnd, cls, gamma, theta_d, nbrs) in enumerate(heads):
            costs = tuple(None if math.isnan(c) else c for c in cols[0][k].tolist())
            nxt = tuple(
                None if i < 0 else (i, b)
                for i, b in zip(cols[1][k].tolist(), cols[2][k].tolist(), strict=True)
            )
            hops = tuple(None if c is None else h for c, h in zip(costs, cols[3][k].tolist(), strict=True))
            out.append(SweptReport(rid, rnd, cls, gamma, theta_d, costs, nxt, hops, nbrs))
        return out


SWEPT_REPORTS = SweptReports()
