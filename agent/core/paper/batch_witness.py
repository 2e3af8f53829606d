"""agent/core/paper/witness.py along a batch core's edges, as columns: what each robot's readings bound
of each neighbour, and which offers they refute. The same floats from the same functions as the scalar
node (the class compared in columns, theta_d by `refutes_theta` itself, again only where an edge's theta_d
changed), held
to it by tests/test_batch_core.py."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from agent.core.columns import S_CODE, SM_CODE, Bools, Floats, Ints
from agent.core.paper.columns import Messages
from agent.core.paper.witness import Seen, refutes_theta
from agent.core.types import ObjectSpec


class EdgeWitness:
    """Per edge of a batch core (in its order): witness.Seen of the owner's readings of the neighbour."""

    def __init__(self, witnessed: Sequence[Sequence[float]]) -> None:
        """`witnessed`: Seen's fields, each a column over the edges."""
        self.cols = [np.array(col, np.float64) for col in witnessed]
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
