"""The swept model's claim rule: whether a neighbour's cost for one of its heading bins is backed by the
signed word of the (robot, bin) it names as that bin's next state.

The paper's rule (agent/core/paper/evidence.py) bounds one cost and one next hop; here a robot claims a
cost per heading bin h, each naming its next state (j, h'), and its envelope carries each named j's
signed advert as proof (docs/protocol.md, "The signed swept state"). A bin's claim is admitted when the
proof is j's, names the claimant among the robots j senses, is fresh enough, offers a route at h'
under the claim's seq, the hops are one more, and the cost is at least j's cost at h' plus the least
that any move from the claimant to j can cost (`least_edge`): the translation term of Table 1 at the
distance j measured to the claimant, alpha or 1 whichever is smaller. A move's true cost is
c * F * d + tau * |turn| with c in {1, alpha}, so an honest claim always passes; a liar can lower a
bin's cost at most to its neighbours' cheapest bin plus that least edge (docs/security.md, "Swept
claims"). The turn a move must make, and whether it is admissible at all, are not checked here: only the
receivers of a move into a robot see both robots' scans.

Pure: no crypto, no clock, no I/O, no numpy (a robot alone loads none); the batch form is
agent/core/swept/batch_evidence.py, held to this one by tests/test_swept_evidence.py.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import NamedTuple

from agent.core.adversary import PROOF_WINDOW
from agent.core.swept.node import SweptMessage
from agent.core.swept.place import BINS
from agent.core.types import CostParams, Metric

MAX_HOPS = (1 << 16) - 1  # the swept wire's hop counts saturate there (agent/core/swept/wire.py)

# An honest claim is w + c_j with w >= least_edge, summed in float64 from the claimant's own range to j,
# which the proof gives as j's range to it rounded to float32: the slack covers both roundings (relative
# to the costs involved, and to the least edge), far below any edge that matters.
SLACK_RELATIVE, EDGE_SLACK = 1e-9, 1e-6

Next = tuple[int, int] | None  # (neighbour id, its bin); None: no next state (no route, or the goal)


class SweptAdvert(NamedTuple):
    """One robot's signed statement of one round in the swept model, decoded."""

    sender: int
    msg: SweptMessage
    nexts: tuple[Next, ...]  # per own bin: the next state of its route
    heard: Mapping[int, float]  # the neighbours of the sender's reading -> its range to each [m]


def least_edge(cost: CostParams, distance: float) -> float:
    """The least a move between two robots `distance` [m] apart can cost: Table 1's translation with
    the smaller of 1 and alpha, no turn."""
    d = 1.0 if cost.metric is Metric.HOPS else distance
    return min(1.0, cost.alpha) * cost.force * d


def floor_of(cost: CostParams, proof_cost: float, distance: float) -> float:
    """The lowest claim a proof of cost proof_cost admits from a robot `distance` away (slack included)."""
    least = least_edge(cost, distance)
    return proof_cost + least * (1.0 - EDGE_SLACK) - SLACK_RELATIVE * max(1.0, proof_cost + least)


def check_bins(
    claim: SweptAdvert,
    proofs: Mapping[int, SweptAdvert],
    goal: int,
    cost: CostParams,
    same_seq: bool = True,
    window: int = PROOF_WINDOW,
) -> tuple[str | None, ...]:
    """Per bin of `claim`, None if its cost is admitted on the proof of the robot it names (`proofs`, by
    robot id: what the claimant's envelope carried), else a short reason (a counter name). same_seq:
    the proof's seq must be the claim's (the feasible rule; the plain rule admits an older one, since a
    robot then says each bin's route under the newest seq of them all)."""
    msg = claim.msg
    out: list[str | None] = []
    for h in range(BINS):
        c = msg.costs[h]
        nxt = claim.nexts[h]
        if c is None:
            out.append(None)  # nothing claimed
        elif claim.sender == goal:
            out.append(None if c == 0.0 and msg.hops[h] == 0 and nxt is None else "goal_claim")
        elif nxt is None:
            out.append("no_next_hop")
        else:
            out.append(_check(claim, c, msg.hops[h], nxt, proofs.get(nxt[0]), cost, same_seq, window))
    return tuple(out)


def _check(
    claim: SweptAdvert,
    c: float,
    hops: int,
    nxt: tuple[int, int],
    proof: SweptAdvert | None,
    cost: CostParams,
    same_seq: bool,
    window: int,
) -> str | None:
    j, h2 = nxt
    if proof is None:
        return "no_proof"
    if proof.sender != j:
        return "proof_sender"
    distance = proof.heard.get(claim.sender)
    if distance is None:
        return "not_heard"
    r = claim.msg.round
    if not r - window <= proof.msg.round <= r + window:
        return "proof_round"
    if not 0 <= h2 < BINS or (p := proof.msg.costs[h2]) is None:
        return "proof_no_cost"
    if proof.msg.seq != claim.msg.seq if same_seq else proof.msg.seq > claim.msg.seq:
        return "proof_seq"
    if c < p:
        return "below_proof"
    if c < floor_of(cost, p, distance):
        return "below_edge"
    if hops != min(proof.msg.hops[h2] + 1, MAX_HOPS):
        return "hops"
    return None


def screened(msg: SweptMessage, verdicts: tuple[str | None, ...]) -> SweptMessage:
    """What a claim with some bins refused is handed on as: those bins without a route (hops 0), the
    rest, the seq, the request and the beams kept (the robot still counts for rounds and requests)."""
    if all(v is None for v in verdicts):
        return msg
    costs = tuple(None if v is not None else c for c, v in zip(msg.costs, verdicts, strict=True))
    hops = tuple(0 if v is not None else h for h, v in zip(msg.hops, verdicts, strict=True))
    return msg._replace(costs=costs, hops=hops)
