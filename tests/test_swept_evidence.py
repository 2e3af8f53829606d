"""The swept claim rule: its columns (agent/core/swept/batch_evidence.py) against its specification
(agent/core/swept/evidence.py check_bins) on the same random honest and forged claims, bin by bin; an
honest claim is always admitted, the issue's cost-0 claim never unless a neighbour is the goal."""

from __future__ import annotations

import random

import numpy as np
import pytest
from swept_lies import bin_columns, forged, honest_claim, random_proof

from agent.core.swept.batch_evidence import REASONS, check_bin_claims
from agent.core.swept.evidence import SweptAdvert, check_bins, screened
from agent.core.swept.place import BINS
from agent.core.types import CostParams, Metric

GOAL = 0


def _cost(rng: random.Random) -> CostParams:
    return CostParams(
        alpha=rng.choice([0.0, 0.5, 1.0, 2.0]),
        force=rng.choice([1.0, 0.7]),
        torque=rng.choice([0.0, 1.0]),
        metric=rng.choice([Metric.EUCLIDEAN, Metric.HOPS]),
        model="swept",
    )


def _honest(rng: random.Random, cost: CostParams) -> tuple[SweptAdvert, dict[int, SweptAdvert]]:
    sender = rng.randrange(1, 12)
    rnd, seq = rng.randrange(0, 40), rng.randrange(0, 4)
    nexts = rng.sample([j for j in range(12) if j != sender], rng.randint(1, 3))
    proofs = {j: random_proof(rng, j, sender, rnd + rng.randrange(-2, 3), seq) for j in nexts}
    return honest_claim(rng, sender, list(proofs.values()), cost, rnd), proofs


@pytest.mark.parametrize("seed", range(4))
def test_the_columns_give_check_bins_verdict_on_every_bin(seed: int) -> None:
    rng = random.Random(seed)
    seen: set[str | None] = set()
    for _ in range(20):
        cost = _cost(rng)
        same_seq = rng.random() < 0.8
        pairs = []
        for _ in range(30):
            claim, proofs = _honest(rng, cost)
            pairs.append(forged(rng, claim, proofs, GOAL) if rng.random() < 0.7 else (claim, proofs))
        want = [check_bins(c, p, GOAL, cost, same_seq) for c, p in pairs]
        codes = check_bin_claims(*bin_columns(pairs), GOAL, cost, same_seq)
        got = [tuple(REASONS[k] for k in row) for row in codes.tolist()]
        assert got == want
        seen.update(v for row in want for v in row)
    assert seen == set(REASONS)  # every reason, and admission, drawn


@pytest.mark.parametrize("seed", range(3))
def test_an_honest_claim_is_admitted_and_cost_zero_refused(seed: int) -> None:
    rng = random.Random(100 + seed)
    for _ in range(200):
        cost = _cost(rng)
        claim, proofs = _honest(rng, cost)
        assert check_bins(claim, proofs, GOAL, cost) == (None,) * BINS
        zeros = tuple(None if c is None else 0.0 for c in claim.msg.costs)
        zero = claim._replace(msg=claim.msg._replace(costs=zeros))
        verdicts = check_bins(zero, proofs, GOAL, cost)
        for h, nxt in enumerate(claim.nexts):
            if nxt is None:
                continue
            p = proofs[nxt[0]]
            at_zero = cost.metric is Metric.EUCLIDEAN and p.heard[claim.sender] == 0.0
            free = p.msg.costs[nxt[1]] == 0.0 and (cost.alpha == 0.0 or at_zero)
            assert (verdicts[h] is None) == free
        shown = screened(zero.msg, verdicts)
        for c, v, z in zip(shown.costs, verdicts, zeros, strict=True):
            assert (c is None) == (v is not None or z is None)


def test_no_claims_no_verdicts() -> None:
    codes = check_bin_claims(*bin_columns([]), GOAL, CostParams(model="swept"))
    assert codes.shape == (0, BINS) and codes.dtype == np.int8
