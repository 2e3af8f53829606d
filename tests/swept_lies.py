"""Swept claims, honest and forged, and their proofs: for the differential tests of the swept claim rule
(tests/test_swept_evidence.py, tests/test_batch_swept.py)."""

from __future__ import annotations

import random
from collections.abc import Mapping, Sequence

import numpy as np

from agent.core.columns import NONE
from agent.core.swept.batch_evidence import BinClaims, BinProofs, no_bin_proofs
from agent.core.swept.evidence import MAX_HOPS, SweptAdvert, least_edge
from agent.core.swept.node import SweptMessage
from agent.core.swept.place import BINS
from agent.core.types import CostParams

Pair = tuple[SweptAdvert, Mapping[int, SweptAdvert]]


def honest_claim(
    rng: random.Random, sender: int, proofs: Sequence[SweptAdvert], cost: CostParams, round_no: int
) -> SweptAdvert:
    """A claim each of whose bins goes through some bin of one of `proofs` (robots that hear sender),
    with a move of at least the least edge: what an honest robot says."""
    costs: list[float | None] = []
    hops: list[int] = []
    nexts: list[tuple[int, int] | None] = []
    seq = proofs[0].msg.seq if proofs else 0
    for _ in range(BINS):
        options = [
            (p, h2) for p in proofs for h2 in range(BINS) if p.msg.costs[h2] is not None and p.msg.seq == seq
        ]
        if not options or rng.random() < 0.25:
            costs.append(None)
            hops.append(0)
            nexts.append(None)
            continue
        p, h2 = rng.choice(options)
        c = p.msg.costs[h2]
        assert c is not None
        w = least_edge(cost, p.heard[sender]) * rng.choice([1.0, 1.0, 1.3]) + rng.choice([0.0, 0.0, 0.4])
        costs.append(w + c)
        hops.append(min(p.msg.hops[h2] + 1, MAX_HOPS))
        nexts.append((p.sender, h2))
    msg = SweptMessage(round_no, tuple(costs), tuple(hops), seq, False, (1.0,))
    return SweptAdvert(sender, msg, tuple(nexts), {})


def random_proof(rng: random.Random, sender: int, hears: int, round_no: int, seq: int) -> SweptAdvert:
    costs = tuple(None if rng.random() < 0.3 else rng.choice([0.0, rng.uniform(0, 8)]) for _ in range(BINS))
    hops = tuple(0 if c is None else rng.choice([0, 3, MAX_HOPS - 1, MAX_HOPS]) for c in costs)
    heard = {j: rng.uniform(0.05, 2.0) for j in rng.sample(range(20), rng.randrange(0, 4))}
    heard[hears] = float(np.float32(rng.choice([0.0, 0.3, rng.uniform(0.05, 2.0)])))
    msg = SweptMessage(round_no, costs, hops, seq, False, (1.0,))
    return SweptAdvert(sender, msg, (None,) * BINS, heard)


def forged(rng: random.Random, claim: SweptAdvert, proofs: dict[int, SweptAdvert], goal: int) -> Pair:
    """The claim and its proofs with one thing changed: what a liar or a stale neighbour could send."""
    msg = claim.msg
    costs, hops, nexts = list(msg.costs), list(msg.hops), list(claim.nexts)
    h = rng.randrange(BINS)
    change = rng.randrange(13)
    if change == 0:  # cost 0 everywhere: the attack
        costs = [0.0] * BINS
    elif change == 1 and costs[h] is not None:
        costs[h] = max(0.0, costs[h] - rng.choice([1e-3, 0.5, 1e-12]))  # type: ignore[operator]
    elif change == 2:
        nexts[h] = None
    elif change == 3 and nexts[h] is not None:
        proofs = {j: p for j, p in proofs.items() if j != nexts[h][0]}  # type: ignore[index]
    elif change == 4 and nexts[h] is not None:
        j = nexts[h][0]  # type: ignore[index]
        proofs = {**proofs, j: proofs[j]._replace(sender=j + 1)} if j in proofs else proofs
    elif change == 5 and nexts[h] is not None:
        j = nexts[h][0]  # type: ignore[index]
        if j in proofs:
            heard = {k: d for k, d in proofs[j].heard.items() if k != claim.sender}
            proofs = {**proofs, j: proofs[j]._replace(heard=heard)}
    elif change == 6:
        msg = msg._replace(round=msg.round + rng.choice([9, 10, -9, 8, -8]))
    elif change == 7:
        msg = msg._replace(seq=msg.seq + rng.choice([1, -1, 5]))
    elif change == 8:
        hops[h] = hops[h] + rng.choice([1, -1])
    elif change == 9 and nexts[h] is not None:
        nexts[h] = (nexts[h][0], rng.choice([BINS, -1, rng.randrange(BINS)]))  # type: ignore[index]
    elif change == 10 and claim.sender != goal:
        claim = claim._replace(sender=goal)
    elif change == 11:
        costs[h] = rng.uniform(0, 10)
        hops[h] = rng.randrange(0, 40)
    msg = msg._replace(costs=tuple(costs), hops=tuple(hops))
    return claim._replace(msg=msg, nexts=tuple(nexts)), proofs


def bin_columns(pairs: Sequence[Pair]) -> tuple[BinClaims, BinProofs]:
    """The columns of these claims and the proofs their next states name."""
    n = len(pairs)
    claims = BinClaims(
        np.array([c.sender for c, _ in pairs], np.int64).reshape(n),
        np.array([c.msg.round for c, _ in pairs], np.int64).reshape(n),
        np.array([[np.nan if x is None else x for x in c.msg.costs] for c, _ in pairs], float).reshape(
            n, BINS
        ),
        np.array([c.msg.hops for c, _ in pairs], np.int64).reshape(n, BINS),
        np.array([c.msg.seq for c, _ in pairs], np.int64).reshape(n),
        np.array([[NONE if x is None else x[0] for x in c.nexts] for c, _ in pairs], np.int64).reshape(
            n, BINS
        ),
        np.array([[NONE if x is None else x[1] for x in c.nexts] for c, _ in pairs], np.int64).reshape(
            n, BINS
        ),
    )
    proofs = no_bin_proofs(n)
    for k, (claim, offered) in enumerate(pairs):
        for h, nxt in enumerate(claim.nexts):
            p = None if nxt is None else offered.get(nxt[0])
            if p is None:
                continue
            proofs.present[k, h] = True
            proofs.sender[k, h], proofs.round[k, h], proofs.seq[k, h] = p.sender, p.msg.round, p.msg.seq
            d = p.heard.get(claim.sender)
            proofs.distance[k, h] = np.nan if d is None else d
            h2 = nxt[1]  # type: ignore[index]
            if 0 <= h2 < BINS and (pc := p.msg.costs[h2]) is not None:
                proofs.cost[k, h], proofs.hops[k, h] = pc, p.msg.hops[h2]
    return claims, proofs
