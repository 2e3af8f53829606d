"""The damped next hop of the swept batch core (SweptNode's `_next` and `_kept`, per bin, as columns).

With the mission's next_hop_every > 1 a bin keeps its next hop (robot, bin) for that many rounds: a
better route waits until then, unless the kept one stops offering a feasible route (reading note 11;
agent/core/swept/node.py is the specification, tests/test_batch_swept.py holds the two together).
`held` is the kept next hop as id * BINS + bin + 1 (0: none), `kept` the rounds it has been kept.
"""

from __future__ import annotations

import numpy as np

from agent.core.columns import Bools, Floats, Ints
from agent.core.swept.place import BINS


def hold_kept(
    held: Ints,
    kept: Ints,
    every: int,
    route: Bools,
    r: tuple[Floats, Ints, Ints, Ints, Ints],
    mine: Bools,
    offer: Floats,
    o_hops: Ints,
    o_seq: Ints,
    at: Ints,
    via_id: Ints,
) -> None:
    """Where a (robot, bin)'s best route (`route`; r: its cost, hops, seq, next id and next bin, changed
    in place) is not via the next hop it keeps, has kept it fewer than `every` rounds and that one
    still offers a feasible route (`mine`, per offer (edge, h, h'), the edge's robot at[e] and
    neighbour via_id[e]): the kept one's offer instead."""
    r_cost, r_hops, r_seq, r_id, r_bin = r
    cur = held - 1  # (n, BINS): id * BINS + bin, -1 none
    mine_cur = cur[at]  # per priced edge and own bin: the next hop its robot keeps there
    bin_cur = np.maximum(mine_cur, 0) % BINS
    offers = (mine_cur >= 0) & (via_id[:, None] == mine_cur // BINS)
    offers &= np.take_along_axis(mine, bin_cur[:, :, None], axis=2)[:, :, 0]
    e_i, h_i = np.nonzero(offers)
    via = np.full(held.shape, -1, np.int64)
    via[at[e_i], h_i] = e_i  # neighbour ids are unique in a reading: at most one edge per (robot, bin)
    rows, bins = np.nonzero(route & (via >= 0) & (r_id * BINS + r_bin != cur) & (kept < every))
    e, b2 = via[rows, bins], cur[rows, bins] % BINS
    r_cost[rows, bins] = offer[e, bins, b2]
    r_hops[rows, bins] = o_hops[e, 0, b2] + 1
    r_seq[rows, bins] = o_seq[e, 0, 0]
    r_id[rows, bins] = via_id[e]
    r_bin[rows, bins] = b2


def kept_after(
    held: Ints, kept: Ints, every: int, nexts: Bools, r_id: Ints, r_bin: Ints
) -> tuple[Ints, Ints]:
    """(held, kept) after a round whose next hops are (r_id, r_bin) where `nexts`: one more round of
    a next hop kept, or 1 for a new one (none counts as one too)."""
    new = np.where(nexts, r_id * BINS + r_bin + 1, 0)
    return new, np.where(new == held, np.minimum(kept + 1, every), 1)
