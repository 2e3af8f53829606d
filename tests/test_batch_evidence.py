"""The vectorised claim rule (agent/core/paper/batch_evidence.py) against the specification
(agent/core/paper/evidence.py check_claim): the same random claims and proofs, honest and forged, must get
the same verdict, claim by claim."""

from __future__ import annotations

import random

import numpy as np
import pytest

from agent.core.columns import NONE
from agent.core.paper.batch_evidence import REASONS, Claims, Proofs, check_claims
from agent.core.paper.evidence import Advert, check_claim
from agent.core.paper.wire import MAX_HOPS
from agent.core.types import SafetyClass, StateMessage

GOAL = 0


def _random_pair(rng: random.Random) -> tuple[Advert, Advert | None]:
    """An honest claim with its proof, then maybe one thing changed: what a liar or a stale
    neighbour could send."""
    sender = rng.choice([GOAL, *range(1, 12)])
    nxt = rng.choice([j for j in range(12) if j != sender])
    p_round = rng.randrange(0, 40)
    p_cost = rng.choice([0.0, 1.0, 2.5, 1e6])
    p_hops = rng.choice([0, 1, 7, MAX_HOPS - 1, MAX_HOPS])
    seq = rng.randrange(0, 6)
    proof_msg = StateMessage(p_round, SafetyClass.S, p_cost, None, p_hops, seq, False)
    heard = frozenset(rng.sample(range(12), rng.randrange(0, 6)) + [sender])
    proof = Advert(nxt, proof_msg, rng.choice([None, 3]), heard)
    w = rng.choice([0.0, 0.5, 3.0])
    msg = StateMessage(p_round + rng.randrange(0, 3), SafetyClass.S, p_cost + w, None,
                       min(p_hops + 1, MAX_HOPS), seq, False)  # fmt: skip
    claim = Advert(sender, msg, nxt, frozenset())
    if sender == GOAL and rng.random() < 0.7:
        claim = claim._replace(msg=msg._replace(cost=0.0, hops=0), next_hop=None)
    change = rng.randrange(14)
    if change == 0:
        claim = claim._replace(msg=claim.msg._replace(cost=None, hops=0))
    elif change == 1:
        claim = claim._replace(msg=claim.msg._replace(cost=max(0.0, p_cost - rng.choice([0.5, 1e-9, 1.0]))))
    elif change == 2:
        claim = claim._replace(next_hop=None)
    elif change == 3:
        return claim, None
    elif change == 4:
        proof = proof._replace(sender=(nxt + 1) % 12)
    elif change == 5:
        proof = proof._replace(heard=proof.heard - {sender})
    elif change == 6:
        claim = claim._replace(msg=claim.msg._replace(round=p_round + rng.choice([9, 10, -1, -5])))
    elif change == 7:
        proof = proof._replace(msg=proof_msg._replace(cost=None))
    elif change == 8:
        claim = claim._replace(msg=claim.msg._replace(seq=seq + rng.choice([1, 5, -1])))
    elif change == 9:
        claim = claim._replace(msg=claim.msg._replace(hops=claim.msg.hops + rng.choice([1, -1, 2])))
    elif change == 10:
        claim = claim._replace(msg=claim.msg._replace(hops=0, cost=rng.choice([0.0, 1.0])))
    return claim, proof


def _columns(pairs: list[tuple[Advert, Advert | None]]) -> tuple[Claims, Proofs]:
    def f(x: float | None) -> float:
        return np.nan if x is None else x

    claims = Claims(
        np.array([c.sender for c, _ in pairs], np.int64),
        np.array([c.msg.round for c, _ in pairs], np.int64),
        np.array([f(c.msg.cost) for c, _ in pairs]),
        np.array([c.msg.hops for c, _ in pairs], np.int64),
        np.array([c.msg.seq for c, _ in pairs], np.int64),
        np.array([NONE if c.next_hop is None else c.next_hop for c, _ in pairs], np.int64),
    )
    blank = Advert(NONE, StateMessage(0, SafetyClass.U, None, None, 0, 0, False), None, frozenset())
    ps = [blank if p is None else p for _, p in pairs]
    proofs = Proofs(
        np.array([p is not None for _, p in pairs], bool),
        np.array([p.sender for p in ps], np.int64),
        np.array([p.msg.round for p in ps], np.int64),
        np.array([f(p.msg.cost) for p in ps]),
        np.array([p.msg.hops for p in ps], np.int64),
        np.array([p.msg.seq for p in ps], np.int64),
        np.array([c.sender in p.heard for (c, _), p in zip(pairs, ps)], bool),
    )
    return claims, proofs


@pytest.mark.parametrize("seed", range(5))
def test_the_vectorised_rule_gives_check_claims_verdict_on_every_claim(seed: int) -> None:
    rng = random.Random(seed)
    pairs = [_random_pair(rng) for _ in range(3000)]
    codes = check_claims(*_columns(pairs), GOAL)
    got = [REASONS[k] for k in codes.tolist()]
    want = [check_claim(c, p, GOAL) for c, p in pairs]
    assert got == want
    # the inputs reach every verdict, admitted included
    assert set(want) == set(REASONS)


def test_no_claims_no_verdicts() -> None:
    codes = check_claims(*_columns([]), GOAL)
    assert codes.shape == (0,)
