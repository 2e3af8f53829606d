"""encoded_sizes (agent/core/swept/wire.py), the memory runner's byte count of a round's messages,
against its specification len(encode(message)), row by row: hop counts past uint8 and saturating,
seqs and rounds past their counters' bits, requests, scans of no beams up to past a bin8's length."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.core.swept.node import SweptMessage
from agent.core.swept.place import BINS
from agent.core.swept.wire import encode, encoded_sizes

_row = st.tuples(
    st.lists(st.integers(0, 70_000), min_size=BINS, max_size=BINS),
    st.integers(0, 1 << 20),
    st.booleans(),
)


@settings(max_examples=80, deadline=None)
@given(
    st.lists(_row, min_size=1, max_size=6), st.sampled_from([0, 1, 63, 64, 90, 360]), st.integers(0, 1 << 12)
)
def test_sizes_are_those_of_the_encoded_messages(rows: list, beams: int, round_no: int) -> None:
    hops = np.array([h for h, _, _ in rows], np.int64)
    seq = np.array([s for _, s, _ in rows], np.int64)
    request = np.array([r for _, _, r in rows], bool)
    got = encoded_sizes(hops, seq, request, beams, round_no)
    for k, (h, s, r) in enumerate(rows):
        costs = tuple(1.5 if x else None for x in h)
        msg = SweptMessage(round_no, costs, tuple(h), s, r, (0.5,) * beams)
        assert got[k] == len(encode(msg))
