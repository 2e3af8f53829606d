"""The liar's moves (agent/run/liar.py over Zenoh, deploy/launch/memory/ in memory, one runner per
model) and how old a claim's proof may be, pure and the same in every cost model.

What a rogue robot sends in each of its rounds, and why a receiver refuses each move that is not a
claim, whole (a claim goes through its model's claim rule, agent/core/paper/evidence.py and its like
in each model's room): a seq > 0 needs the goal's token, a round older than held is stale for
the synchronizer, and a core of robot j is refused on robot N's key.
"""

from __future__ import annotations

from enum import Enum

# How many rounds a proof may be apart from its claim. A robot's next hop is at most a round apart from
# it under the alpha-synchronizer, and a proof is the next hop's advertisement the robot stepped on; the
# slack covers a next hop heard late, a robot that jumped forward, and a next hop that ran ahead (the
# synchronizer then hands over its oldest later message). Only the lower bound is about replays: a
# proof from ahead of its claim is as fresh as any.
PROOF_WINDOW = 8


class Move(str, Enum):
    """What the liar sends in one round."""

    CLAIM = "claim"  # cost C through its cheapest neighbour (per heading bin where a model has them), its advert as proof
    SEQ = "seq"  # the claim with seq + SEQ_JUMP and no token
    SEQ_SIGNED = "seq_signed"  # the same with a token signed by its own key
    REPLAY = "replay"  # its own envelope of some rounds ago
    REPLAY_OTHER = "replay_other"  # a neighbour's old envelope, put on its own key


# Never two refused moves in a row: the neighbours wait for the liar's next round as for a lost message,
# and two missing rounds would hold them until they drop it (they do, but only after their timeout).
# Every kind of move early on (a neighbour's envelope needs only one held, its own old one REPLAY_AGE
# rounds of lying): a rogue the swarm settles around within a few rounds has tried them all.
CYCLE = (
    Move.CLAIM,
    Move.REPLAY_OTHER,
    Move.CLAIM,
    Move.SEQ,
    Move.CLAIM,
    Move.SEQ_SIGNED,
    Move.CLAIM,
    Move.REPLAY,
    Move.CLAIM,
)
SEQ_JUMP = 5  # how far it tries to advance the sequence number
REPLAY_AGE = 6  # [rounds] how old the messages it replays are

REFUSED_AS = {
    Move.SEQ: "seq_token",
    Move.SEQ_SIGNED: "seq_token",
    Move.REPLAY: "stale",
    Move.REPLAY_OTHER: "signer",
}


def move(rounds_since: int) -> Move:
    """The liar's move in its `rounds_since`-th round as a liar (0: the first)."""
    return CYCLE[rounds_since % len(CYCLE)]
