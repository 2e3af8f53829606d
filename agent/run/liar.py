"""The liar: robot N's agent replaced by one that holds N's real credentials and lies (docs/security.md).

It runs rounds like an honest robot (the same synchronizer, the same sensing), but what it says is
its own: cost `claim_cost` through its cheapest neighbour (hops and seq of that neighbour's latest
advertisement, which it carries as its proof), and, in its cycle of rounds, a seq it has no token for
(none, then one it signed itself) and replays of old messages (its own, and a neighbour's on its own
key). The claim rule (agent/core/paper/evidence.py) admits the claim only when it is at least the proof's
cost; the wire refuses the rest whole. The in-memory runners (deploy/launch/memory/) model the same
cycle (agent/core/adversary.py). A move it cannot make yet (no envelope old enough, or none of a
neighbour that is its own) leaves that round a claim and is tried again the next, for a cycle's length
at most; a refused move is put twice, COPY_AFTER apart; the first of each move it makes is a line on
stderr (tests read it). A model with its own signer lies through that signer's `lying()` (per
heading bin where a model has them: agent/signing/liars/).
"""

from __future__ import annotations

import asyncio
import functools
import math
import sys
import time
from collections import Counter, deque
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

from agent.core.adversary import CYCLE, REPLAY_AGE, SEQ_JUMP, Move, move
from agent.core.models import model_of, rogue_refusal
from agent.core.paper.node import BellmanFordNode
from agent.core.paper.wire import MAX_HOPS, encode
from agent.core.types import Mission, NodeReport, SafetyClass, SensorReading, StateMessage
from agent.interfaces import Actuator, Sensors, Transport
from agent.protocol.keys import Keys
from agent.run.agent import Agent, AgentConfig, Signer, UnfitMission
from agent.signing.envelope import Proof, encode_core, encode_envelope, make_token, sign_core
from agent.signing.signers import LoneSigner

if TYPE_CHECKING:
    import zenoh

# [s] after a refused move's put, the same payload again: a router takes one put of a key each 0.1 ms
# and drops the rest (docs/security.md "Floods"), and a put queued behind the one before (a busy
# router, or a liar stepping two rounds at once) reaches it within that. A copy well after the first
# is refused and counted as it was; nothing else in the liar's run rests on one put.
COPY_AFTER = 0.05


class LiarSigner(LoneSigner):
    """A LoneSigner whose seal makes the liar's move of the round (set in `move` before each seal)."""

    def __init__(self, honest: LoneSigner) -> None:
        super().__init__(
            honest.id, honest.roster, honest.key, honest.goal, verify_direct=honest.verify_direct,
            verifier=honest.verifier,
        )  # fmt: skip
        self.move = Move.CLAIM
        self.said = Move.CLAIM  # the move its latest seal made: `move`, or the claim if it could not
        self._claims: deque[bytes] = deque(maxlen=REPLAY_AGE // 2)  # its latest claims' envelopes

    def cheapest(self, inbox: Mapping[int, StateMessage]) -> tuple[int, StateMessage] | None:
        """The neighbour with the lowest cost (then the lowest id) whose envelope it holds."""
        held = [(m.cost, j, m) for j, m in inbox.items() if m.cost is not None and self._entry(j, m)]
        if not held:
            return None
        _, j, m = min(held, key=lambda c: (c[0], c[1]))
        return j, m

    def seal(
        self,
        state24: bytes,
        msg: StateMessage,
        next_hop: int | None,
        heard: frozenset[int],
        inbox: Mapping[int, StateMessage],
    ) -> bytes:
        what, payload = self.move, None
        if what is Move.REPLAY and len(self._claims) == self._claims.maxlen:
            payload = self._claims[0]
        elif what is Move.REPLAY_OTHER:
            payload = self._old_of_a_neighbour()
        elif what in (Move.SEQ, Move.SEQ_SIGNED):
            payload = self._seq_try(msg, next_hop, heard, inbox, signed=what is Move.SEQ_SIGNED)
        if payload is None:  # nothing old enough to replay yet: the claim
            what = Move.CLAIM
            payload = super().seal(state24, msg, next_hop, heard, inbox)
            self._claims.append(payload)
        self.said = what
        return payload

    def _proof_of(self, next_hop: int | None, inbox: Mapping[int, StateMessage]) -> Proof | None:
        h = None if next_hop is None or next_hop not in inbox else self._entry(next_hop, inbox[next_hop])
        return None if h is None else Proof(h.env.core, h.env.sig)

    def _seq_try(
        self,
        msg: StateMessage,
        next_hop: int | None,
        heard: frozenset[int],
        inbox: Mapping[int, StateMessage],
        *,
        signed: bool,
    ) -> bytes:
        """The claim under seq + SEQ_JUMP: with no token, or with one it signed itself."""
        seq = msg.seq + SEQ_JUMP
        core = encode_core(self.id, encode(msg._replace(seq=seq)), next_hop, sorted(heard))
        token = make_token(self.key, self.roster, self.goal, seq) if signed else None
        return encode_envelope(sign_core(self.key, self.roster, core), token, self._proof_of(next_hop, inbox))

    def _old_of_a_neighbour(self) -> bytes | None:
        """The oldest envelope it holds of the neighbour it heard longest, as that neighbour sent it."""
        for rounds in sorted(self._held.values(), key=len, reverse=True):
            for rnd in sorted(rounds):
                env = rounds[rnd].env
                if not env.vouched:  # a packed neighbour's row has no envelope of its own
                    return encode_envelope(Proof(env.core, env.sig), env.token, env.proof)
        return None


class Liar(Agent):
    """Robot N's agent, lying: the honest step (sensing, class, the claims it hears screened), then
    its own word instead of the node's. Its reports say what it claims."""

    def __init__(
        self,
        rid: int,
        mission: Mission,
        transport: Transport,
        sensors: Sensors,
        config: AgentConfig,
        clock: Callable[[], float] = time.monotonic,
        signer: Signer | None = None,
        actuator: Actuator | None = None,
        *,
        claim_cost: float,
        claim_class: SafetyClass | None = None,
        claim_theta: float | None = None,
    ) -> None:
        refusal = rogue_refusal(model_of(mission))
        if refusal is not None:
            raise UnfitMission(refusal)
        if signer is None:
            raise ValueError("the liar lies in signed mode: it needs its robot's --roster and --sign-key")
        # a model with its own signer lies through it (its `lying` signer), the paper's models here
        lying = getattr(signer, "lying", None)
        self.liar: Any = lying() if lying is not None else LiarSigner(signer)  # type: ignore[arg-type]
        super().__init__(rid, mission, transport, sensors, config, clock, self.liar, actuator)
        if claim_class is not None and getattr(self.liar, "lie_step", None) is not None:
            raise UnfitMission("this model's liar lies about its costs only, not its class")
        self.claim_cost = claim_cost
        self.claim_class, self.claim_theta = claim_class, claim_theta  # None: its own
        self.rounds_lied = 0  # the moves of its cycle it made (one it could not make is tried again)
        self._tries = 0  # rounds the current move could not be made
        self.made: Counter[Move] = Counter()  # what it said, by move
        self._refused_move = False  # this round's move is one its neighbours refuse whole

    def _signed_step(
        self,
        signer: Signer,
        rnd: int,
        reading: SensorReading,
        inbox: dict[int, StateMessage],
        heard: frozenset[int],
    ) -> tuple[NodeReport, bytes]:
        what = move(self.rounds_lied)
        lie_step = getattr(self.liar, "lie_step", None)
        if lie_step is not None:  # a model's own liar says its whole round
            out: tuple[NodeReport, bytes] = lie_step(self.node, rnd, reading, inbox, self.claim_cost, what)
            self._said(what, rnd)
            return out
        node = self.node
        assert isinstance(node, BellmanFordNode), "the liar lies in models of robots and Table 1's kind"
        report, msg, inbox = self.liar.checked_step(node, rnd, reading, inbox)
        self.liar.move = what
        best = self.liar.cheapest(inbox)
        if best is None:  # nobody to name: the claim rule refuses it, it claims all the same
            nxt, hops, seq = None, 0, msg.seq
        else:
            nxt, m = best
            hops, seq = min(m.hops + 1, MAX_HOPS), m.seq
        msg = msg._replace(cost=self.claim_cost, hops=hops, seq=seq, request=False)
        report = report._replace(cost=self.claim_cost, next_hop=nxt, hops=hops, seq=seq, request=False)
        if (
            self.claim_class is not None
        ):  # its neighbours' readings witness these (agent/core/paper/witness.py)
            msg = msg._replace(cls=self.claim_class, theta_d=self.claim_theta)
            report = report._replace(cls=self.claim_class, theta_d=self.claim_theta)
        payload = self.liar.seal(encode(msg), msg, report.next_hop, heard, inbox)
        self._said(what, rnd)
        return report, payload

    def _said(self, what: Move, rnd: int) -> None:
        """Its signer's seal of round rnd made `said`, asked for `what`: the cycle goes on once the move
        is made, or after a cycle's length of rounds it could not be (each such round was a claim, so no
        two refused moves follow each other, and one move it never can make does not stop the others)."""
        said: Move = self.liar.said
        self._tries = 0 if said is what else self._tries + 1
        if said is what or self._tries >= len(CYCLE):
            self.rounds_lied += 1
            self._tries = 0
        self.made[said] += 1
        self._refused_move = said is not Move.CLAIM
        if self._refused_move and self.made[said] == 1:
            print(f"liar: robot {self.id} made {said.value} in round {rnd}", file=sys.stderr, flush=True)

    def _publish(self, payload: bytes, now: float, *, repeat: bool = False) -> None:
        super()._publish(payload, now, repeat=repeat)
        if self._refused_move and not repeat:
            asyncio.get_running_loop().call_later(COPY_AFTER, self._copy, payload)

    def _copy(self, payload: bytes) -> None:
        if self._stop is None and not self._loss.lost():  # its transport closes once it stops
            self.counters["sent"] += 1
            self.transport.publish_state(payload)


async def wait_gone(conf: zenoh.Config, keys: Keys, rid: int, timeout: float) -> None:
    """Until robot rid's agent holds no liveliness token (the one it replaces was killed); TimeoutError
    after `timeout` [s]."""

    import zenoh

    def present() -> bool:  # a blocking get, off the event loop
        with zenoh.open(conf) as session:
            replies = session.liveliness().get(keys.alive(rid), timeout=2.0)
            return any(r.ok is not None for r in replies)

    async with asyncio.timeout(timeout):
        while await asyncio.to_thread(present):
            await asyncio.sleep(0.1)


def main(argv: list[str] | None = None) -> int:
    from agent.core.limits import MAX_COST
    from agent.flags import real
    from agent.run.process import build_parser, run_agents_from_args
    from agent.zenoh.config import config_from_args

    parser = build_parser()
    parser.prog = "python -m agent.run.liar"
    parser.description = __doc__.split("\n\n")[0]
    parser.add_argument(
        "--claim-cost", type=real(0.0, MAX_COST), required=True, metavar="C", help="the cost it advertises"
    )
    parser.add_argument(
        "--claim-class", choices=("S", "SM"), help="the class it advertises (default: its own)"
    )
    parser.add_argument(
        "--claim-theta", type=real(0.0, math.pi), metavar="RAD",
        help="with --claim-class SM: the theta_d it advertises [rad, own frame, 0 <= RAD < pi]",
    )  # fmt: skip
    args = parser.parse_args(argv)
    if (args.claim_theta is not None) != (args.claim_class == "SM"):
        parser.error("--claim-theta goes with --claim-class SM, and only with it")
    if args.claim_theta is not None and args.claim_theta >= math.pi:
        parser.error("--claim-theta must be below pi")
    if len(args.ids) != 1:
        parser.error("a liar is one robot: --ids N")
    if args.roster is None or args.sign_key is None:
        parser.error("the liar lies in signed mode: give its robot's --roster and --sign-key")
    (rid,) = args.ids
    wait = 30.0 if args.ready_timeout is None else args.ready_timeout
    try:
        asyncio.run(wait_gone(config_from_args(args, "client"), Keys(args.swarm), rid, wait))
    except TimeoutError:
        print(f"liar: robot {rid}'s agent is still alive after {wait:g} s", file=sys.stderr)
        return 1
    lie = None if args.claim_class is None else SafetyClass(args.claim_class)
    liar = functools.partial(Liar, claim_cost=args.claim_cost, claim_class=lie, claim_theta=args.claim_theta)
    return run_agents_from_args(args, args.ids, liar)


if __name__ == "__main__":
    sys.exit(main())
