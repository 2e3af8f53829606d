"""The liar of the swept model (agent/run/liar.py): robot N's signed state, lying per heading bin.

Its cycle is the paper liar's (agent/core/adversary.py). A claim is cost C at every bin, each through
the neighbour's bin the swept claim rule lets it name most cheaply (that bin's cost plus the least edge
to that neighbour, at its own range to it), with that neighbour's signed core as proof, hops one more
and the neighbour's seq; the other moves are the claim under seq + SEQ_JUMP (without a token, then
with one it signed itself), its own envelope of some rounds ago, and a neighbour's old envelope put on
its own key. The in-memory runner models the same (deploy/launch/memory/swept.py).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping

from agent.core.adversary import REPLAY_AGE, SEQ_JUMP, Move
from agent.core.swept import wire as swept_wire
from agent.core.swept.evidence import MAX_HOPS, Next, least_edge
from agent.core.swept.node import SweptMessage, SweptNode, SweptReport
from agent.core.swept.place import BINS
from agent.core.types import SensorReading
from agent.signing.envelope import Proof, make_token, sign_core
from agent.signing.swept import SweptSigner, encode_swept_core, encode_swept_envelope


class SweptLiarSigner(SweptSigner):
    """A SweptSigner that says the liar's move of each round instead of the node's word."""

    def __init__(self, honest: SweptSigner) -> None:
        super().__init__(
            honest.id, honest.roster, honest.key, honest.goal, verify_direct=honest.verify_direct,
            verifier=honest.verifier,
        )  # fmt: skip
        self._claims: deque[bytes] = deque(maxlen=REPLAY_AGE // 2)  # its latest claims' envelopes
        self.said = Move.CLAIM  # the move its latest lie_step made: `what`, or the claim if it could not

    def _cheapest(self, reading: SensorReading, inbox: Mapping[int, SweptMessage], node: SweptNode) -> Next:
        best: tuple[float, int, int] | None = None
        for nb in reading.neighbors:
            m = inbox.get(nb.id)
            if m is None or self._entry(nb.id, m) is None:
                continue
            for h2, c in enumerate(m.costs):
                if c is not None:
                    key = (c + least_edge(node.mission.cost, nb.range), nb.id, h2)
                    best = key if best is None or key < best else best
        return None if best is None else (best[1], best[2])

    def lie_step(
        self,
        node: SweptNode,
        rnd: int,
        reading: SensorReading,
        inbox: dict[int, SweptMessage],
        claim_cost: float,
        what: Move,
    ) -> tuple[SweptReport, bytes]:
        """The honest step (the claims it hears screened), then its own word: the report says the claim."""
        report, msg, inbox = self.checked_step(node, rnd, reading, inbox)
        nxt = self._cheapest(reading, inbox, node)
        if nxt is None:  # nobody to name: the claim rule refuses it, it claims all the same
            hops, seq = (0,) * BINS, msg.seq
        else:
            m = inbox[nxt[0]]
            hops, seq = (min(m.hops[nxt[1]] + 1, MAX_HOPS),) * BINS, m.seq
        nexts = (nxt,) * BINS
        msg = msg._replace(costs=(claim_cost,) * BINS, hops=hops, seq=seq, request=False)
        report = report._replace(costs=msg.costs, next=nexts, hops=hops, seq=seq, request=False)
        payload = None
        if what is Move.REPLAY and len(self._claims) == self._claims.maxlen:
            payload = self._claims[0]
        elif what is Move.REPLAY_OTHER:
            payload = self._old_of_a_neighbour()
        elif what in (Move.SEQ, Move.SEQ_SIGNED):
            payload = self._seq_try(msg, nexts, reading, inbox, signed=what is Move.SEQ_SIGNED)
        if payload is None:  # nothing old enough to replay yet: the claim
            what = Move.CLAIM
            payload = self.seal(msg, nexts, reading, inbox)
            self._claims.append(payload)
        self.said = what
        return report, payload

    def _seq_try(
        self,
        msg: SweptMessage,
        nexts: tuple[Next, ...],
        reading: SensorReading,
        inbox: Mapping[int, SweptMessage],
        *,
        signed: bool,
    ) -> bytes:
        """The claim under seq + SEQ_JUMP: with no token, or with one it signed itself."""
        seq = msg.seq + SEQ_JUMP
        core = encode_swept_core(self.id, swept_wire.encode(msg._replace(seq=seq)), nexts, reading.neighbors)
        token = make_token(self.key, self.roster, self.goal, seq) if signed else None
        proofs = []
        for j in sorted({n[0] for n in nexts if n is not None}):
            h = None if j not in inbox else self._entry(j, inbox[j])
            if h is not None:
                proofs.append(Proof(h.env.core, h.env.sig))
        return encode_swept_envelope(sign_core(self.key, self.roster, core), token, proofs)

    def _old_of_a_neighbour(self) -> bytes | None:
        """The oldest envelope it holds of the neighbour it heard longest, as that neighbour sent it."""
        for rounds in sorted(self._envs.values(), key=len, reverse=True):
            for rnd in sorted(rounds):
                env = rounds[rnd].env
                if not env.vouched:  # a packed neighbour's row has no envelope of its own
                    return encode_swept_envelope(Proof(env.core, env.sig), env.token, env.proofs)
        return None
