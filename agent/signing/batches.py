"""Signed batches: a packed process's signer, and the checks of other processes' batches.

In signed mode (docs/protocol.md, "Signed batches") a packed process signs one batch per round with
its signer's key (agent/signing/material.py), attaches the goal's token of every seq its rows carry, the signed
core of every next hop that speaks alone (proofs) and its rows' own signed cores for the robots alone
that hear them (certs). A receiver checks a batch whole (its signature, that every row is its signer's,
the tokens: a row whose seq has no valid token is dropped), then the claims of the rows it uses
(agent/run/packed/loop.py with agent/core/paper/batch_evidence.py; StateBus for robots alone, `BatchReader.lone_rows`).
A model without a claim rule signs and tokens its batches the same way (its `lone_signer` part's
module reads them); they carry no claim evidence.
"""

from __future__ import annotations

import hashlib
from collections import Counter
from collections.abc import Container

import numpy as np

from agent.core.batch_frame import BatchError
from agent.core.columns import NONE, Bools, Ints
from agent.core.paper.batch_wire import StateBatch, decode_batch
from agent.core.paper.evidence import Advert
from agent.core.paper.wire import encode
from agent.core.wire import WireError
from agent.signing.envelope import (
    Envelope,
    Proof,
    Token,
    encode_core,
    make_token,
    parse_core,
    sign_core,
)
from agent.signing.material import Roster, SigningKey, verify
from agent.signing.signers import Signing
from agent.signing.verifier import Verifier

BATCH_CONTEXT = b"swarmpath/batch/2/"
_TOKENS_KEPT = 64  # the newest seqs' tokens a process keeps to attach to its rows
NO_SIG = bytes(64)  # of a row the publisher sent no cert for: no receiver takes it as a proof


class BatchReader:
    """One receiving process's checks of signed batches (a packed process, or StateBus for the robots
    alone of a process). Verified tokens and cores are cached by the Verifier."""

    def __init__(self, roster: Roster, goal: int, verifier: Verifier | None = None) -> None:
        self.roster, self.goal = roster, goal
        self.verifier = verifier or Verifier(roster, goal)
        self.tokens: dict[int, bytes] = {}  # seq -> the goal's signature, verified
        signers = roster.signers
        top = max((max(roster.ids_of(cn), default=0) for cn in signers), default=0)
        # per robot id, its signer's index (-1: none) and whether that signer hosts it alone
        self.signer_ix: Ints = np.full(top + 2, -1, np.int64)
        self.alone: Bools = np.zeros(top + 2, bool)
        for k, cn in enumerate(signers):
            ids = np.array(roster.ids_of(cn), np.int64)
            self.signer_ix[ids] = k
            self.alone[ids] = len(ids) == 1
        self._context = BATCH_CONTEXT + roster.context

    def signer_of(self, ids: Ints) -> Ints:
        """Per id, its signer's index, -1 for an id the roster does not know."""
        inside = (ids >= 0) & (ids < len(self.signer_ix))
        out: Ints = np.full(len(ids), -1, np.int64)
        out[inside] = self.signer_ix[ids[inside]]
        return out

    def is_alone(self, j: int) -> bool:
        """Is robot j its signer's only robot (it speaks alone, on its own key)?"""
        return 0 <= j < len(self.alone) and bool(self.alone[j])

    def batch_bytes(self, body: bytes) -> bytes:
        """What a batch's signature signs: the context, then a digest of the batch (SHA-256 runs in
        hardware here, where Ed25519 would hash a batch of thousands of rows twice itself)."""
        return self._context + hashlib.sha256(body).digest()

    def open(self, payload: bytes, run: tuple[int, int]) -> tuple[StateBatch, Counter[str]]:
        """The batch of run's publisher, checked whole (BatchError: refused), its rows without a valid
        token dropped (not sent), counted."""
        batch = decode_batch(payload, *run)
        if batch.signed is None or batch.evidence is None:
            raise BatchError("unsigned")
        sent, counts = self.checked(
            run, batch.ids, batch.sent, batch.msgs.seq, batch.evidence.tokens, batch.signed
        )
        return batch._replace(sent=sent), counts

    def checked(
        self,
        run: tuple[int, int],
        ids: Ints,
        sent: Bools,
        seq: Ints,
        tokens: list[tuple[int, bytes]],
        signed: tuple[bytes, bytes],
    ) -> tuple[Bools, Counter[str]]:
        """A signed batch's rows checked whole: every row its publisher's signer's, the signature; the
        rows taken (sent) less those whose seq has no valid token, counted."""
        cn = self.roster.signer_of(run[0])
        if cn is None:
            raise BatchError("signer")
        k = self.roster.signers.index(cn)
        if np.any(self.signer_of(ids) != k):
            raise BatchError("signer")
        body, sig = signed
        if not verify_with(self.roster, cn, sig, self.batch_bytes(body)):
            raise BatchError("signature")
        counts: Counter[str] = Counter()
        valid = [s for s, t in tokens if self.take_token(Token(s, t))]
        untokened = sent & (seq > 0)
        for s in valid:  # a handful of seqs at most: the goal's newest ones
            untokened &= seq != s
        if np.any(untokened):
            counts["seq_token"] += int(np.count_nonzero(untokened))
            sent = sent & ~untokened
        return sent, counts

    def take_token(self, token: Token) -> bool:
        if self.tokens.get(token.seq) == token.sig:
            return True
        if not self.verifier.token_ok(token):
            return False
        self.keep(token.seq, token.sig)
        return True

    def keep(self, seq: int, sig: bytes) -> None:
        self.tokens[seq] = sig
        if len(self.tokens) > _TOKENS_KEPT:  # the oldest seqs are long out of use
            del self.tokens[min(self.tokens)]

    def certs(self, batch: StateBatch) -> dict[int, tuple[bytes, bytes, frozenset[int]]]:
        """A batch's certs by robot (core, signature, heard), those that name one of its rows."""
        assert batch.evidence is not None
        rows = set(batch.ids.tolist())
        out: dict[int, tuple[bytes, bytes, frozenset[int]]] = {}
        for core, sig in batch.evidence.certs:
            try:
                robot, _, _, heard, _ = parse_core(core)
            except WireError:
                continue
            if robot in rows:
                out[robot] = (core, sig, heard)
        return out

    def lone_rows(
        self, payload: bytes, run: tuple[int, int], watched: Container[int]
    ) -> tuple[list[tuple[int, Envelope]], Counter[str]]:
        """The rows of a signed batch that robots alone of this process watch, each as the Envelope
        its robot would have sent alone (agent/signing/material.py): its cert as its signed core, its token,
        the proof it carries. A row whose next hop is hosted by its own signer, or by another packed
        one, is vouched for by the batch's signer (checked here: the batch's signature); one through
        a robot alone must carry that robot's core, which the receiving robot checks (check_claim).
        BatchError: refused whole. (The batches of the models over robots.)"""
        batch, counts = self.open(payload, run)
        assert batch.evidence is not None
        ev = batch.evidence
        certs = self.certs(batch)
        entries: list[tuple[int, Envelope]] = []
        for k, rid in enumerate(batch.ids.tolist()):
            if rid not in watched or not batch.sent[k]:
                continue
            msg = batch.msgs.message(k, batch.round)
            j = int(ev.next_hop[k])
            nh = None if j == NONE else j
            cert = certs.get(rid)
            if cert is None:
                core, sig, heard = encode_core(rid, encode(msg), nh, ()), NO_SIG, frozenset[int]()
            else:
                core, sig, heard = cert
                self.verifier.trust(Proof(core, sig))  # under the batch's signature
            carried = ev.proofs.get(rid)
            proof = None if carried is None else Proof(*carried)
            needs_proof = nh is None or rid == self.goal or proof is not None or self.is_alone(nh)
            token = None if msg.seq <= 0 else Token(msg.seq, self.tokens[msg.seq])
            advert = Advert(rid, msg, nh, heard)
            entries.append((rid, Envelope(advert, core, sig, token, proof, vouched=not needs_proof)))
        return entries, counts


def verify_with(roster: Roster, cn: str, sig: bytes, data: bytes) -> bool:
    return verify(roster.key_of(cn), sig, data)


class BatchSigner:
    """A packed process's signer: signs its batches and its rows' certs, and, for the goal's signer,
    issues the goal's tokens."""

    def __init__(self, reader: BatchReader, key: SigningKey, cn: str) -> None:
        self.reader, self.key, self.cn = reader, key, cn
        self.roster = reader.roster
        self.goal_signer = self.roster.signer_of(reader.goal) == cn

    def sign_batch(self, body: bytes) -> bytes:
        return self.key.sign(self.reader.batch_bytes(body))

    def sign_core(self, core: bytes) -> Proof:
        signed = sign_core(self.key, self.roster, core)
        self.reader.verifier.trust(signed)  # it may come back as a robot alone's proof
        return signed

    def tokens(self, seq: Ints) -> list[Token]:
        """The goal's tokens of these seqs (those this process holds or issues)."""
        return [t for s in np.unique(seq[seq > 0]).tolist() if (t := self.token(s)) is not None]

    def token(self, seq: int) -> Token | None:
        """The token of seq (one held, or a new one if this process signs for the goal)."""
        sig = self.reader.tokens.get(seq)
        if sig is not None:
            return Token(seq, sig)
        if not self.goal_signer:
            return None
        token = make_token(self.key, self.roster, self.reader.goal, seq)
        self.reader.keep(seq, token.sig)
        return token


def batch_signer(signing: Signing, goal: int) -> BatchSigner:
    """A packed process's signer from its signing material (agent/run/process.py --roster, --sign-key)."""
    return BatchSigner(BatchReader(signing.roster, goal, signing.verifier(goal)), signing.key, signing.cn)
