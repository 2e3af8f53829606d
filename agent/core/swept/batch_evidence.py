"""The swept claim rule of agent/core/swept/evidence.py for many claims at once, as numpy columns.

A packed process and the in-memory runner check every (robot, bin) claim they use each round.
`check_bin_claims` gives, bin by bin, the verdict `check_bins` gives for the same claim and proof
(tests/test_swept_evidence.py drives both with the same random honest and forged inputs and requires
identical verdicts); check_bins stays the specification.

Pure: no crypto, no clock, no I/O. Whoever builds the proof columns has checked their signatures, or
knows them.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from agent.core.adversary import PROOF_WINDOW
from agent.core.columns import NONE, Bools, Floats, Ints
from agent.core.swept.evidence import EDGE_SLACK, MAX_HOPS, SLACK_RELATIVE
from agent.core.swept.place import BINS
from agent.core.types import CostParams, Metric

Codes = npt.NDArray[np.int8]

# check_bins' reasons by code, in the order it tries them; code 0 is admitted
REASONS: tuple[str | None, ...] = (
    None, "goal_claim", "no_next_hop", "no_proof", "proof_sender", "not_heard", "proof_round",
    "proof_no_cost", "proof_seq", "below_proof", "below_edge", "hops",
)  # fmt: skip
ADMITTED = 0


class BinClaims(NamedTuple):
    """SweptAdverts as columns: one row per claim, (n, BINS) per bin."""

    sender: Ints  # (n,)
    round: Ints  # (n,)
    costs: Floats  # (n, BINS) NaN: no cost
    hops: Ints  # (n, BINS)
    seq: Ints  # (n,)
    next_id: Ints  # (n, BINS) NONE: no next state
    next_bin: Ints  # (n, BINS)


class BinProofs(NamedTuple):
    """Per (claim, bin), what the proof offered for the robot its next state names says."""

    present: Bools  # (n, BINS) a proof of that robot was offered
    sender: Ints  # (n, BINS)
    round: Ints  # (n, BINS)
    cost: Floats  # (n, BINS) the proof's cost at the named bin; NaN: none (or no such bin)
    hops: Ints  # (n, BINS) the proof's hops at the named bin
    seq: Ints  # (n, BINS)
    distance: Floats  # (n, BINS) [m] the proof's range to the claimant; NaN: it does not sense it


def least_edges(cost: CostParams, distance: Floats) -> Floats:
    """least_edge per element."""
    d = np.ones_like(distance) if cost.metric is Metric.HOPS else distance
    out: Floats = min(1.0, cost.alpha) * cost.force * d
    return out


def check_bin_claims(
    claims: BinClaims,
    proofs: BinProofs,
    goal: int,
    cost: CostParams,
    same_seq: bool = True,
    window: int = PROOF_WINDOW,
) -> Codes:
    """Per (claim, bin), the index in REASONS of check_bins' verdict (0: admitted)."""
    c, p = claims, proofs
    at_goal = (c.sender == goal)[:, None]
    rnd = c.round[:, None]
    in_window = (rnd - window <= p.round) & (p.round <= rnd + window)
    seq = c.seq[:, None]
    seq_bad = (p.seq != seq) if same_seq else (p.seq > seq)
    least = least_edges(cost, p.distance)
    floor = p.cost + least * (1.0 - EDGE_SLACK) - SLACK_RELATIVE * np.maximum(1.0, p.cost + least)
    with np.errstate(invalid="ignore"):  # NaN proofs are ruled out by earlier conditions
        conditions = [
            np.isnan(c.costs),
            at_goal & ((c.costs != 0.0) | (c.hops != 0) | (c.next_id != NONE)),
            np.broadcast_to(at_goal, c.costs.shape),
            c.next_id == NONE,
            ~p.present,
            p.sender != c.next_id,
            np.isnan(p.distance),
            ~in_window,
            (c.next_bin < 0) | (c.next_bin >= BINS) | np.isnan(p.cost),
            seq_bad,
            c.costs < p.cost,
            c.costs < floor,
            c.hops != np.minimum(p.hops + 1, MAX_HOPS),
        ]
    choices = [ADMITTED, 1, ADMITTED, *range(2, len(REASONS))]
    out: Codes = np.select(conditions, choices, default=ADMITTED).astype(np.int8)
    return out


def no_bin_proofs(n: int) -> BinProofs:
    """n claims with no proof offered for any bin (to be filled in where one is)."""
    shape = (n, BINS)
    return BinProofs(
        np.zeros(shape, bool),
        np.full(shape, NONE, np.int64),
        np.zeros(shape, np.int64),
        np.full(shape, np.nan),
        np.zeros(shape, np.int64),
        np.zeros(shape, np.int64),
        np.full(shape, np.nan),
    )


def screen_columns(costs: Floats, hops: Ints, codes: Codes) -> int:
    """Refused bins lose their route in place (cost NaN, hops 0); returns how many were refused."""
    bad = codes != ADMITTED
    costs[bad], hops[bad] = np.nan, 0
    return int(np.count_nonzero(bad))
