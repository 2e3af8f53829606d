"""agent/core/paper/witness.py along a batch core's edges, as columns: what each robot's readings bound
of each neighbour, and which offers they refute. The same floats from the same functions as the scalar
node (the class compared in columns, theta_d by `refutes_theta` itself, once per edge and theta), held
to it by tests/test_batch_core.py."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from agent.core.columns import S_CODE, SM_CODE, Bools, Floats, Ints
from agent.core.paper.columns import Messages
from agent.core.paper.witness import Seen, could_refute_theta, refutes_theta
from agent.core.types import ObjectSpec


class EdgeWitness:
    """Per edge of a batch core (in its order): witness.Seen of the owner's readings of the neighbour."""

    def __init__(self, witnessed: Sequence[Seen]) -> None:
        self.seen = witnessed
        self.upper: Floats = np.array([w.upper for w in witnessed], np.float64)  # [m] d_min at most
        self.lower: Floats = np.array([w.lower for w in witnessed], np.float64)  # [m] and at least
        self.theta_edges: Bools = np.array([could_refute_theta(w) for w in witnessed], bool)
        self._theta: dict[tuple[int, float], bool] = {}  # (edge, theta) -> what refutes_theta said

    def refuted(
        self, edges: Ints, m: Messages, offered: Bools, rel_heading: Floats, obj: ObjectSpec
    ) -> tuple[Bools, Bools]:
        """Along `edges` (positions among all), holding `m` (with `offered`, a cost) and turned by
        `rel_heading`: (the class is refuted, the class passes but its theta_d is refuted)."""
        upper, lower = self.upper[edges], self.lower[edges]
        half_max, half_min = obj.max_dim / 2.0, obj.min_dim / 2.0
        cls = (m.cls == S_CODE) & (upper < half_max) | (m.cls == SM_CODE) & (
            (upper < half_min) | (lower >= half_max)
        )
        theta: Bools = np.zeros(len(edges), bool)
        ask = np.flatnonzero(
            offered & (m.cls == SM_CODE) & ~np.isnan(m.theta) & ~cls & self.theta_edges[edges]
        )
        if len(ask):
            turned = m.theta[ask] + rel_heading[ask]  # into the owner's frame, as the node turns it
            memo, witnessed = self._theta, self.seen
            for i, e, t in zip(ask.tolist(), edges[ask].tolist(), turned.tolist(), strict=True):
                said = memo.get((e, t))
                if said is None:
                    said = memo[(e, t)] = refutes_theta(t, witnessed[e], obj)
                theta[i] = said
        return cls, theta
