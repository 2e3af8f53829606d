"""The signers of robots that speak alone: a process's Signing (its key, roster and verifiers), and per
robot a LoneSigner (the paper model: every claim screened with the claim rule, the chosen next hop's
proof verified); a model without a claim rule has its own signer beside this module."""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Container, Iterable, Mapping
from typing import TYPE_CHECKING, TypeVar

from cryptography.hazmat.primitives.serialization import (
    Encoding,
    PublicFormat,
)

from agent.core.paper import wire
from agent.core.paper.evidence import PROOF_WINDOW, Advert, check_claim, refused
from agent.core.paper.node import BellmanFordNode
from agent.core.types import NodeReport, SensorReading, StateMessage
from agent.core.wire import WireError
from agent.signing.envelope import (
    Envelope,
    Proof,
    Token,
    encode_core,
    encode_envelope,
    make_token,
    sign_core,
)
from agent.signing.material import Roster, SigningKey
from agent.signing.verifier import Verifier

if TYPE_CHECKING:  # a batch reader opens its rows for the robots alone here (batches.py imports this)
    from agent.signing.batches import BatchReader

S = TypeVar("S", bound="Speaker")


class Signing:
    """One agent process's signing material: the roster and its own key, checked to sign for its robots."""

    def __init__(self, roster: Roster, key: SigningKey, cn: str) -> None:
        self.roster = roster
        self.key = key
        self.cn = cn
        self._verifiers: dict[int, Verifier] = {}

    @classmethod
    def load(
        cls, roster_path: str | os.PathLike[str], key_path: str | os.PathLike[str], ids: Iterable[int]
    ) -> Signing:
        """ValueError unless the key is the roster's signer of every robot in ids."""
        roster = Roster.load(roster_path)
        key = SigningKey.load(key_path)
        cns = {roster.signer_of(i) for i in ids}
        if len(cns) != 1 or None in cns:
            raise ValueError(
                f"{roster_path}: these robots do not have exactly one signer: {sorted(map(str, cns))}"
            )
        cn = cns.pop()
        assert cn is not None
        if roster.key_of(cn).public_bytes(Encoding.Raw, PublicFormat.Raw) != key.public:
            raise ValueError(f"{key_path}: not the key of signer {cn!r} in {roster_path}")
        return cls(roster, key, cn)

    def verifier(self, goal: int) -> Verifier:
        """The process's one Verifier (and its caches) for the swarm of this goal."""
        v = self._verifiers.get(goal)
        if v is None:
            v = self._verifiers[goal] = Verifier(self.roster, goal)
        return v

    def lone(self, rid: int, goal: int, kind: type[S]) -> S:
        """The signer of robot rid alone in its process, of the kind its cost model signs with (the
        model's `lone_signer` part: LoneSigner for the models over robots)."""
        return kind(rid, self.roster, self.key, goal, verifier=self.verifier(goal))


HOLD_ROUNDS = PROOF_WINDOW + 2  # rounds of each neighbour's envelopes kept: a proof is at most this old


# The newest seqs' tokens a robot keeps to attach to its own messages: a robot that retracts goes back to
# the seq of its feasibility distance, which may be a few seqs old by then.
_TOKENS_KEPT = 32


class _Held:
    """A neighbour's envelope of one round and, once screened, the verdict on its claim."""

    __slots__ = ("env", "proof", "screened", "verdict")

    def __init__(self, env: Envelope) -> None:
        self.env = env
        self.screened = False
        self.verdict: str | None = None  # once screened: None admitted, else the reason
        self.proof: Advert | None = None  # env.proof parsed, once screened


class Speaker:
    """What every signer of a robot alone holds: its identity, the tokens of the newest seqs it heard
    (to attach to its own messages) and the sorted ids of its reading."""

    def __init__(
        self,
        rid: int,
        roster: Roster,
        key: SigningKey,
        goal: int,
        *,
        verify_direct: bool = False,
        verifier: Verifier | None = None,
    ) -> None:
        self.id = rid
        self.roster = roster
        self.key = key
        self.goal = goal
        # shared by a process's robots and its StateBus: what one of them verified, none verifies again
        self.verifier = verifier or Verifier(roster, goal)
        self.verify_direct = verify_direct  # also verify the chosen next hop's own signature
        self.counters: Counter[str] = Counter()  # claims refused and proofs failed, by reason
        self._tokens: dict[int, Token] = {}  # seq -> token, the newest few
        self._heard_of: frozenset[int] | None = None
        self._heard: list[int] = []
        # neighbour -> round -> its envelope: the paper's claims are checked on them (LoneSigner); a
        # signer without a claim rule keeps none
        self._held: dict[int, dict[int, _Held]] = {}

    def forget(self, keep: frozenset[int]) -> None:
        """Drop what neighbours no longer watched said."""
        for j in [j for j in self._held if j not in keep]:
            del self._held[j]

    def _learn(self, token: Token) -> None:
        if token.seq not in self._tokens:
            self._tokens[token.seq] = token
            if len(self._tokens) > _TOKENS_KEPT:
                del self._tokens[min(self._tokens)]

    def _signed(
        self, state: bytes, seq: int, next_hop: int | None, heard: frozenset[int]
    ) -> tuple[Proof, Token | None]:
        """This round's signed core and the token of its seq (the goal makes its own)."""
        if heard is not self._heard_of:
            self._heard_of, self._heard = heard, sorted(heard)
        signed = sign_core(self.key, self.roster, encode_core(self.id, state, next_hop, self._heard))
        token = None
        if seq > 0:
            token = self._tokens.get(seq)
            if token is None and self.id == self.goal:
                token = make_token(self.key, self.roster, self.goal, seq)
                self._learn(token)
        return signed, token


class LoneSigner(Speaker):
    """The signed state of one robot that speaks alone (agent/run/agent.py Agent in signed mode).

    In: each neighbour's envelope is opened (token checked) and kept by round; at the step every inbox
    message is screened with check_claim, and the proof of the neighbour the node chose is verified
    (screen, then chosen_ok). Out: seal() signs this round's core and attaches the token of its seq and
    the proof it used.
    """

    # --- in ----------------------------------------------------------------------------------------

    def open(self, sender: int, payload: object, near_round: int, near_seq: int) -> StateMessage:
        """The state message of sender's envelope (kept for the step); raises WireError. An Envelope
        object comes from this process's StateBus, which checked it (a packed neighbour's row)."""
        if isinstance(payload, Envelope):
            env = payload
        elif not isinstance(payload, bytes):
            raise WireError("types", "another model's row in the paper model")
        else:
            env = self.verifier.open(payload, sender, near_round, near_seq)
        if env.token is not None:
            self._learn(env.token)
        msg = env.advert.msg
        rounds = self._held.get(sender)
        if rounds is None:
            rounds = self._held[sender] = {}
        rounds[msg.round] = _Held(env)
        if len(rounds) > HOLD_ROUNDS:
            del rounds[min(rounds)]
        return msg

    def _entry(self, j: int, msg: StateMessage) -> _Held | None:
        rounds = self._held.get(j)
        h = None if rounds is None else rounds.get(msg.round)
        return h if h is not None and h.env.advert.msg == msg else None

    def screen(self, inbox: dict[int, StateMessage]) -> dict[int, StateMessage]:
        """The inbox with every claim check_claim refuses turned into no route (counted by reason)."""
        out = inbox
        for j, msg in inbox.items():
            if msg.cost is None:
                continue
            h = self._entry(j, msg)
            reason = "unheld" if h is None else self._verdict(h)
            if reason is not None:
                self.counters[reason] += 1
                if out is inbox:
                    out = dict(inbox)
                out[j] = refused(msg)
        return out

    def _verdict(self, h: _Held) -> str | None:
        if not h.screened:
            env = h.env
            if env.vouched:
                v = None
            else:
                try:
                    proof = None if env.proof is None else self.verifier.proof_advert(env.proof, env.advert)
                except WireError:
                    v = "proof_malformed"
                else:
                    v = check_claim(env.advert, proof, self.goal)
                    h.proof = proof
            h.verdict, h.screened = v, True
        return h.verdict

    def chosen_ok(self, next_hop: int | None, inbox: Mapping[int, StateMessage]) -> bool:
        """Is the relayed proof of the chosen next hop genuine? False: refuse that claim (counted) and
        step again without it."""
        if next_hop is None:
            return True
        h = self._entry(next_hop, inbox[next_hop])
        if h is None:  # screened out already: the node cannot have chosen it
            return True
        env = h.env
        ok = (
            env.vouched
            or next_hop == self.goal
            or (  # the goal's claim needs no relayed proof
                env.proof is not None
                and h.proof is not None
                and (
                    self._held_directly(h.proof.sender, env.proof.core)
                    or self.verifier.proof_ok(env.proof, h.proof, env.advert.msg.round)
                )
            )
        )
        if ok and self.verify_direct and not env.vouched:
            ok = self.verifier.core_ok(Proof(env.core, env.sig), next_hop)
        if not ok:
            h.verdict, h.screened = "proof_signature", True
            self.counters["proof_signature"] += 1
        return ok

    def _held_directly(self, j: int, core: bytes) -> bool:
        rounds = self._held.get(j)
        return rounds is not None and any(h.env.core == core and not h.env.vouched for h in rounds.values())

    def checked_step(
        self, node: BellmanFordNode, rnd: int, reading: SensorReading, inbox: dict[int, StateMessage]
    ) -> tuple[NodeReport, StateMessage, dict[int, StateMessage]]:
        """The node's step on the claims that check_claim admits; a chosen next hop whose proof does
        not verify is refused and the step redone from the state before it (each redo refuses one more
        neighbour, so this ends). Also the inbox it stepped on."""
        saved = node.seq, node.fd
        inbox = self.screen(inbox)
        report, msg = node.step(rnd, reading, inbox)
        while not self.chosen_ok(report.next_hop, inbox):
            assert report.next_hop is not None
            node.seq, node.fd = saved
            inbox = {**inbox, report.next_hop: refused(inbox[report.next_hop])}
            report, msg = node.step(rnd, reading, inbox)
        return report, msg, inbox

    def step(
        self,
        node: BellmanFordNode,
        rnd: int,
        reading: SensorReading,
        inbox: dict[int, StateMessage],
        heard: frozenset[int],
    ) -> tuple[NodeReport, bytes]:
        """The checked step and its envelope."""
        report, msg, inbox = self.checked_step(node, rnd, reading, inbox)
        return report, self.seal(wire.encode(msg), msg, report.next_hop, heard, inbox)

    @staticmethod
    def batch_rows(
        reader: BatchReader, payload: bytes, run: tuple[int, int], watched: Container[int]
    ) -> tuple[list[tuple[int, Envelope]], Counter[str]]:
        """The rows of a signed batch that robots alone here watch, as their Envelopes (lone_rows)."""
        return reader.lone_rows(payload, run, watched)

    # --- out ---------------------------------------------------------------------------------------

    def seal(
        self,
        state24: bytes,
        msg: StateMessage,
        next_hop: int | None,
        heard: frozenset[int],
        inbox: Mapping[int, StateMessage],
    ) -> bytes:
        """This round's envelope: the signed core, the token of msg's seq, the proof it used."""
        signed, token = self._signed(state24, msg.seq, next_hop, heard)
        proof = None
        if next_hop is not None and next_hop in inbox:
            h = self._entry(next_hop, inbox[next_hop])
            if h is not None:
                proof = Proof(h.env.core, h.env.sig)
        return encode_envelope(signed, token, proof)
