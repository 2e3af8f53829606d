"""agent/core/paper/witness.py along a batch core's edges, as columns: what each robot's readings bound
of each neighbour, and which offers they refute. The same floats from the same functions as the scalar
node (the class compared in columns, theta_d by `refutes_theta` itself, again only where an edge's theta_d
changed), held
to it by tests/test_batch_core.py."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from agent.core.columns import S_CODE, SM_CODE, Bools, Floats, Ints
from agent.core.paper.columns import Messages
from agent.core.paper.witness import SLACK_ABSOLUTE, SLACK_RELATIVE, Seen, hits, refutes_theta, seen
from agent.core.types import ObjectSpec, SensorReading


class EdgeWitness:
    """Per edge of a batch core (in its order): witness.Seen of the owner's readings of the neighbour."""

    def __init__(self, witnessed: Sequence[Floats]) -> None:
        """`witnessed`: Seen's fields, each a column over the edges (witnessed() below)."""
        self.cols = list(witnessed)
        x, y, self.upper, self.lower, free = self.cols  # upper, lower: [m] d_min at most, at least
        # could_refute_theta, the same float operations in columns
        self.theta_edges: Bools = (free > 0.0) & (x * x + y * y < free * free)
        # per edge, the last theta asked (NaN: none yet) and what refutes_theta said of it: a neighbour's
        # theta_d stays the same round after round
        self._asked: Floats = np.full(len(x), np.nan)
        self._said: Bools = np.zeros(len(x), bool)

    def refuted(
        self, edges: Ints, m: Messages, offered: Bools, rel_heading: Floats, obj: ObjectSpec
    ) -> tuple[Bools, Bools]:
        """Along `edges` (positions among all), holding `m` (with `offered`, a cost) and turned by
        `rel_heading`: (the class is refuted, the class passes but its theta_d is refuted)."""
        if len(edges) == len(self.upper):  # all of them, in order: no copies
            upper, lower, could = self.upper, self.lower, self.theta_edges
        else:
            upper, lower, could = self.upper[edges], self.lower[edges], self.theta_edges[edges]
        half_max, half_min = obj.max_dim / 2.0, obj.min_dim / 2.0
        cls = (m.cls == S_CODE) & (upper < half_max) | (m.cls == SM_CODE) & (
            (upper < half_min) | (lower >= half_max)
        )
        theta: Bools = np.zeros(len(edges), bool)
        ask = np.flatnonzero(offered & (m.cls == SM_CODE) & ~np.isnan(m.theta) & ~cls & could)
        if len(ask):
            turned = m.theta[ask] + rel_heading[ask]  # into the owner's frame, as the node turns it
            at = edges[ask]
            new = np.flatnonzero(self._asked[at] != turned)
            for e, t in zip(at[new].tolist(), turned[new].tolist(), strict=True):
                seen = Seen(*(float(col[e]) for col in self.cols))  # the same floats as witness.seen gave
                self._said[e] = refutes_theta(t, seen, obj)
            self._asked[at[new]] = turned[new]
            theta[ask] = self._said[at]
        return cls, theta


def witnessed(readings: Sequence[SensorReading], reach: float) -> list[Floats]:
    """Seen's five columns over the edges of `readings` (each reading's neighbours in order), as
    witness.seen works each out with `reach`: for a reading of at most one obstacle point (no scan: its
    nearest one) the same float operations in columns, its cosines, sines and hypotenuses from the math
    module as seen takes them; seen itself, edge by edge, for a reading with a scan's points. Start-up
    of a packed process: tens of thousands of robots, a dozen neighbours each."""
    nbs = [nb for r in readings for nb in r.neighbors]
    points = [hits(r) for r in readings]
    degree = np.array([len(r.neighbors) for r in readings], np.int64)
    owner = np.repeat(np.arange(len(readings)), degree)
    rng = np.array([nb.range for nb in nbs], np.float64)
    bearing = [nb.bearing for nb in nbs]
    x = rng * np.array(list(map(math.cos, bearing)), np.float64)
    y = rng * np.array(list(map(math.sin, bearing)), np.float64)
    one = np.array([len(p) == 1 for p in points], bool)[owner]
    nearest = np.array([p[0][:3] if len(p) == 1 else (0.0, 0.0, 0.0) for p in points], np.float64).reshape(
        -1, 3
    )
    px, py, margin = (nearest[owner, c] for c in range(3))
    dist = np.array(list(map(math.hypot, (px - x).tolist(), (py - y).tolist())), np.float64)
    upper = np.where(one, dist + margin, math.inf)  # no point: nothing known
    d = np.array([r.obstacle_range for r in readings], np.float64)[owner]
    with np.errstate(invalid="ignore"):  # the branches np.where does not take: inf - inf
        upper = np.where(upper < math.inf, upper + (SLACK_RELATIVE * (upper + rng) + SLACK_ABSOLUTE), upper)
        known = d < math.inf  # inf or NaN: nothing known of the owner's free space
        slack = SLACK_RELATIVE * (d + rng) + SLACK_ABSOLUTE
        lower = np.where(known, d - rng - slack, -math.inf)
        free = np.where(known, d - slack, -math.inf)
    cols = [x, y, upper, lower, free]
    start = np.concatenate([[0], np.cumsum(degree)]).tolist()
    for k, p in enumerate(points):
        if len(p) > 1:  # a scan's points, with the reach that skips the far ones
            for e, nb in enumerate(readings[k].neighbors, start[k]):
                for col, value in zip(cols, seen(readings[k], nb, p, reach), strict=True):
                    col[e] = value
    return cols
