"""The claim rule of agent/core/paper/evidence.py for many claims at once, as numpy columns.

A packed process checks every row it uses of every batch it receives, each round: thousands of
claims. `check_claims` gives, claim by claim, the verdict `check_claim` gives for the same claim and
proof (tests/test_batch_evidence.py drives both with the same random honest and forged inputs and
requires identical verdicts). check_claim stays the specification.

Pure: no crypto, no clock, no I/O. Whoever builds the proof columns has checked their signatures, or
knows them (its own rows, rows of a batch whose signature it checked).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from agent.core.columns import NONE, Bools, Floats, Ints
from agent.core.paper.evidence import PROOF_WINDOW
from agent.core.paper.wire import MAX_HOPS

Codes = npt.NDArray[np.int8]

# check_claim's reasons by code, in the order it tries them; code 0 is admitted
REASONS: tuple[str | None, ...] = (
    None, "goal_claim", "no_next_hop", "no_proof", "proof_sender", "not_heard", "proof_round",
    "proof_no_cost", "proof_seq", "below_proof", "hops",
)  # fmt: skip
ADMITTED = 0


class Claims(NamedTuple):
    """Adverts as columns (Advert's fields but heard, which only a proof's matters for)."""

    sender: Ints
    round: Ints
    cost: Floats  # NaN: no cost
    hops: Ints
    seq: Ints
    next_hop: Ints  # NONE: none


class Proofs(NamedTuple):
    """Per claim, the advert offered as its proof, if any."""

    present: Bools
    sender: Ints
    round: Ints
    cost: Floats  # NaN: no cost
    hops: Ints
    seq: Ints
    hears: Bools  # the claim's sender is in the proof's heard


def check_claims(claims: Claims, proofs: Proofs, goal: int, window: int = PROOF_WINDOW) -> Codes:
    """Per claim, the index in REASONS of check_claim's verdict (0: admitted)."""
    c, p = claims, proofs
    at_goal = c.sender == goal
    in_window = (c.round - window <= p.round) & (p.round <= c.round + window)
    # first true condition wins, as check_claim's early returns do; NaN compares false
    conditions = [
        np.isnan(c.cost),
        at_goal & ((c.cost != 0.0) | (c.hops != 0) | (c.next_hop != NONE)),
        at_goal,
        c.next_hop == NONE,
        ~p.present,
        p.sender != c.next_hop,
        ~p.hears,
        ~in_window,
        np.isnan(p.cost),
        p.seq != c.seq,
        c.cost < p.cost,
        c.hops != np.minimum(p.hops + 1, MAX_HOPS),
    ]
    choices = [ADMITTED, 1, ADMITTED, *range(2, len(REASONS))]
    out: Codes = np.select(conditions, choices, default=ADMITTED).astype(np.int8)
    return out


def no_proofs(n: int) -> Proofs:
    """n claims with no proof offered (to be filled in where one is)."""
    return Proofs(
        np.zeros(n, bool),
        np.full(n, NONE, np.int64),
        np.zeros(n, np.int64),
        np.full(n, np.nan),
        np.zeros(n, np.int64),
        np.zeros(n, np.int64),
        np.zeros(n, bool),
    )
