"""The liar: robot N's agent replaced by one that holds N's real credentials and lies (docs/security.md).

It runs rounds like an honest robot (the same synchronizer, the same sensing), but what it says is
its own: cost `claim_cost` through its cheapest neighbour (hops and seq of that neighbour's latest
advertisement, which it carries as its proof), and, in its cycle of rounds, a seq it has no token for
(none, then one it signed itself) and replays of old messages (its own, and a neighbour's on its own
key). The claim rule (agent/core/evidence.py) admits the claim only when it is at least the proof's
cost; the wire refuses the rest whole. The in-memory runner (deploy/launch/memory.py) models the same
cycle.
"""

from __future__ import annotations

from enum import Enum


class Move(str, Enum):
    """What the liar sends in one round."""

    CLAIM = "claim"  # cost C through its cheapest neighbour, that neighbour's advertisement as proof
    SEQ = "seq"  # the claim with seq + SEQ_JUMP and no token
    SEQ_SIGNED = "seq_signed"  # the same with a token signed by its own key
    REPLAY = "replay"  # its own envelope of some rounds ago
    REPLAY_OTHER = "replay_other"  # a neighbour's old envelope, put on its own key


CYCLE = (
    Move.CLAIM,
    Move.CLAIM,
    Move.CLAIM,
    Move.SEQ,
    Move.CLAIM,
    Move.SEQ_SIGNED,
    Move.REPLAY,
    Move.REPLAY_OTHER,
)
SEQ_JUMP = 5  # how far it tries to advance the sequence number
REPLAY_AGE = 6  # [rounds] how old the messages it replays are

# Why a receiver refuses each move that is not a claim, whole (a claim goes through the claim rule):
# a seq > 0 needs the goal's token, an older round than held is stale for the synchronizer, and a
# core of robot j is refused on robot N's key.
REFUSED_AS = {
    Move.SEQ: "seq_token",
    Move.SEQ_SIGNED: "seq_token",
    Move.REPLAY: "stale",
    Move.REPLAY_OTHER: "signer",
}


def move(rounds_since: int) -> Move:
    """The liar's move in its `rounds_since`-th round as a liar (0: the first)."""
    return CYCLE[rounds_since % len(CYCLE)]
