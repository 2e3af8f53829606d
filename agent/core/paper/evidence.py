"""The claim rule: whether a neighbour's advertised route is backed by its next hop's own statement.

In signed mode every advertisement names its next hop and carries that next hop's signed
advertisement (its proof). This module only compares values; whoever calls it has checked (or will
check) the signatures. A claim is admitted when its cost is at least the proof's cost, under the same
sequence number, with one hop more, from a proof fresh enough and naming the claimant among the
robots it hears. An honest robot always passes: its cost is w + c_j with w >= 0, its seq and hops are
its next hop's. A liar can then lower its cost at most to its cheapest neighbour's true cost, and
cannot relay a robot two hops away as its next hop (that robot does not name it).

Pure: no crypto, no clock, no I/O.
"""

from __future__ import annotations

from typing import NamedTuple

from agent.core.adversary import PROOF_WINDOW
from agent.core.paper.wire import MAX_HOPS
from agent.core.types import StateMessage

__all__ = ["PROOF_WINDOW", "Advert", "check_claim", "refused"]  # PROOF_WINDOW: its users import it here


class Advert(NamedTuple):
    """One robot's signed statement of one round (the core of docs/protocol.md), decoded."""

    sender: int
    msg: StateMessage
    next_hop: int | None
    heard: frozenset[int]  # ids of the neighbours in the sender's reading that round


def check_claim(claim: Advert, proof: Advert | None, goal: int, window: int = PROOF_WINDOW) -> str | None:
    """None if `claim` is admitted on the strength of `proof`, else a short reason (a counter name)."""
    msg = claim.msg
    if msg.cost is None:
        return None  # nothing claimed
    if claim.sender == goal:
        if msg.cost != 0.0 or msg.hops != 0 or claim.next_hop is not None:
            return "goal_claim"
        return None
    if claim.next_hop is None:
        return "no_next_hop"
    if proof is None:
        return "no_proof"
    if proof.sender != claim.next_hop:
        return "proof_sender"
    if claim.sender not in proof.heard:
        return "not_heard"
    if not msg.round - window <= proof.msg.round <= msg.round + window:
        return "proof_round"
    p = proof.msg
    if p.cost is None:
        return "proof_no_cost"
    if p.seq != msg.seq:
        return "proof_seq"
    if msg.cost < p.cost:
        return "below_proof"
    if msg.hops != min(p.hops + 1, MAX_HOPS):
        return "hops"
    return None


def refused(msg: StateMessage) -> StateMessage:
    """What a refused claim is handed on as: the same message offering no route (class, theta_d,
    seq and request kept, so the robot still counts for rounds and requests)."""
    return msg._replace(cost=None, hops=0)
