"""agent/core/paper/batch_witness.py witnessed (the witness of every edge in columns) against
witness.seen edge by edge, which it stands beside: the same floats, bit for bit, on random readings
with and without a scan, a far or an unknown nearest obstacle, and none or many neighbours."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.core.paper.batch_witness import witnessed
from agent.core.paper.witness import hits, seen
from agent.core.types import NeighborObs, SensorReading

angle = st.floats(-4.0, 4.0)
distance = st.floats(0.0, 12.0)
neighbour = st.builds(NeighborObs, st.integers(0, 99), distance, angle, angle)


@st.composite
def readings(draw: st.DrawFn) -> SensorReading:
    nbs = tuple(draw(st.lists(neighbour, max_size=6)))
    d = draw(st.one_of(distance, st.just(math.inf), st.just(0.0)))
    if not draw(st.booleans()):
        return SensorReading(nbs, d, draw(angle))
    reach = draw(st.floats(0.5, 5.0))
    beams = draw(st.lists(st.one_of(st.floats(0.0, reach), st.just(reach)), min_size=1, max_size=12))
    return SensorReading(nbs, d, draw(angle), tuple(beams), reach, draw(st.floats(0.0, 0.2)))


def _one_by_one(rs: list[SensorReading], reach: float) -> list[list[float]]:
    seen_all = [seen(r, nb, hits(r), reach) for r in rs for nb in r.neighbors]
    return [[s[f] for s in seen_all] for f in range(5)]


@settings(max_examples=300, deadline=None)
@given(st.lists(readings(), max_size=8), st.floats(0.1, 3.0))
def test_the_columns_are_seen_edge_by_edge(rs, reach):
    got = witnessed(rs, reach)
    want = _one_by_one(rs, reach)
    for col, expected in zip(got, want, strict=True):
        assert col.dtype == np.float64
        assert np.array_equal(col, np.array(expected, np.float64), equal_nan=True)
        assert all(
            math.copysign(1.0, a) == math.copysign(1.0, b)
            for a, b in zip(col.tolist(), expected, strict=True)
        )
