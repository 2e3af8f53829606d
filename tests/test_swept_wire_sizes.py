"""encoded_sizes and scan_sizes (agent/core/swept/wire.py), the memory runner's byte count of a round's messages,
against its specification len(encode(message)), row by row: costs shared by bins or not, bins without
a route, hop counts past a byte and saturating, seqs and rounds past their counters' bits, requests,
beams of any value and beams as walls give them (runs, ramps, jumps)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.core.swept.node import SweptMessage
from agent.core.swept.place import BINS, MAX_BEAM_STEPS, step_beams
from agent.core.swept.wire import encode, encoded_sizes, scan_sizes

_cost = st.one_of(st.none(), st.sampled_from([0.0, 1.5, 2.25]), st.floats(0.0, 1e6))
_row = st.tuples(
    st.lists(st.tuples(_cost, st.sampled_from([0, 3, 255, 256, 70_000])), min_size=BINS, max_size=BINS),
    st.integers(0, 1 << 20),
    st.booleans(),
)
_beam = st.one_of(st.sampled_from([0, 1, 63, 64, 8191, 8192, MAX_BEAM_STEPS]), st.integers(0, MAX_BEAM_STEPS))


def _walls(n: int) -> st.SearchStrategy[list[int]]:
    """n beams as walls give them: runs of one value, ramps (a difference the prediction carries on),
    small wobbles and jumps."""
    step = st.one_of(st.just(0), st.integers(-3, 3), st.integers(-300, 300), st.integers(-70_000, 70_000))
    return st.tuples(st.integers(0, MAX_BEAM_STEPS), st.lists(step, min_size=n, max_size=n)).map(
        lambda a: _ramped(*a)
    )


def _ramped(first: int, steps: list[int]) -> list[int]:
    out, slope, v = [], 0, first
    for s in steps[1:] + [0]:
        out.append(v)
        slope = slope if s == 0 else s
        v = min(max(v + slope, 0), MAX_BEAM_STEPS)
    return out[: len(steps)]


@settings(max_examples=80, deadline=None)
@given(
    st.lists(_row, min_size=1, max_size=6),
    st.integers(1, 360).flatmap(
        lambda n: st.lists(
            st.one_of(st.lists(_beam, min_size=n, max_size=n), _walls(n)), min_size=6, max_size=6
        )
    ),
    st.integers(0, 1 << 12),
)
def test_sizes_are_those_of_the_encoded_messages(rows: list, scans: list, round_no: int) -> None:
    costs = np.array([[np.nan if c is None else c for c, _ in b] for b, _, _ in rows])
    hops = np.array([[0 if c is None else h for c, h in b] for b, _, _ in rows], np.int64)
    seq = np.array([s for _, s, _ in rows], np.int64)
    request = np.array([r for _, _, r in rows], bool)
    steps = np.array(scans[: len(rows)], np.uint16)
    scan = np.array([step_beams(s) for s in steps], np.float32)
    got = encoded_sizes(costs, hops, seq, request, scan_sizes(scan), round_no)
    for k, (b, s, r) in enumerate(rows):
        msg = SweptMessage(
            round_no, tuple(c for c, _ in b), tuple(hops[k].tolist()), s, r, step_beams(steps[k])
        )
        assert got[k] == len(encode(msg))
