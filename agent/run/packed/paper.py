"""The paper model's robots of one packed process (agent/run/packed/loop.py): BatchNodes, its batches
(versions 1 and 2) and, in signed mode, the claim checks of every row a source sends."""

from __future__ import annotations

from collections.abc import Iterable
from typing import NamedTuple

import numpy as np

from agent.core.columns import NONE, Bools, Inbox, Ints, same_floats
from agent.core.models import model_of
from agent.core.paper.batch import BatchNodes
from agent.core.paper.batch_evidence import ADMITTED, REASONS, Claims, Codes, Proofs, check_claims, no_proofs
from agent.core.paper.batch_wire import Evidence, StateBatch, decode_batch, encode_batch
from agent.core.paper.columns import Messages, Round
from agent.core.paper.evidence import Advert, check_claim
from agent.core.paper.wire import decode, encode
from agent.core.types import Mission, NodeReport
from agent.core.wire import WireError
from agent.interfaces import Run
from agent.run.packed.delta import merged
from agent.run.packed.held import Held, Sample
from agent.run.packed.loop import Packed
from agent.run.packed.reports import ReportRows
from agent.signing.envelope import Envelope, Proof, encode_core, encode_envelope


class PackedAgents(Packed[BatchNodes, Messages, Round]):
    """The paper model's robots of one process (BatchNodes), with the claim checks of signed mode."""

    def _begin(self, ids: list[int], mission: Mission) -> tuple[BatchNodes, Held[Messages]]:
        # signed mode
        self._hears: Bools = np.zeros(0, bool)  # by robot id: does a hosted robot hear it
        self._hosts: Bools = np.zeros(0, bool)  # by robot id: is it hosted here
        self._edge_keys: Ints = np.zeros(0, np.int64)  # (hosted id, neighbour id) of every edge, sorted
        self._lone: Ints = np.zeros(0, np.int64)  # remote robots heard that speak alone, sorted
        self._cert_rows: Ints = np.zeros(0, np.int64)  # positions of the hosted robots that hear one
        self._said: dict[int, _Said] = {}  # this process's rows by round
        self._said_version = 0  # counts the rounds whose rows differ from the round before's
        self._route_version = 0  # counts the changes of the readings' edges
        self._relay: dict[int, Proof] = {}  # remote robot -> the signed core of what is held from it
        self._checked: dict[int, tuple[Sample, Sample]] = {}  # source -> its sample checked last, as held
        self._refused: dict[int, Sample] = {}  # source -> its rows refused last, as they came
        self._verdicts: dict[int, _Verdicts] = {}  # source -> its last batch's verdicts, and on what
        self._held_before = Messages.empty(0)  # the held rows before the previous step's
        self._held_before_version = -1
        self._kinds_of: tuple[tuple[int, int], Kinds] = ((-1, -1), np.zeros(0, np.int8))  # _kinds
        return model_of(mission).batch(ids, mission), Held(Messages.empty)

    def _route_signed(self, heard: set[int], lone: Ints) -> None:
        owner, nbr = self.nodes.edges()
        self._hears = _mask(heard)
        self._hosts = _mask(self.nodes.ids.tolist())
        self._edge_keys = np.sort(self.nodes.ids[owner] * _SPAN + nbr)
        self._lone = lone
        self._cert_rows = np.unique(owner[np.isin(nbr, self._lone)])
        self._route_version += 1

    # --- the paper model's core, wire and reports ------------------------------------------------------

    def _batch_sample(self, run: Run, payload: bytes) -> Sample[Messages] | None:
        batch = self._open(
            payload, run, decode_batch, None if self.signer is None else self.signer.reader.open
        )
        if batch is None:
            return None
        signed = None if self.signer is None else batch
        return Sample(batch.round, batch.ids, batch.sent, batch.msgs, signed, None, batch.base)

    def _state_sample(self, j: int, payload: bytes) -> Sample[Messages] | None:
        seq = self._near_seq()
        env = None
        try:
            if self.signer is None:
                msg = decode(payload, self.sync.near_round, seq)
            else:
                env = self.signer.reader.verifier.open(payload, j, self.sync.near_round, seq)
                msg = env.advert.msg
                if env.token is not None:
                    self.signer.reader.take_token(env.token)
        except WireError as exc:
            self.bad[exc.reason] += 1
            return None
        msgs, sent = Messages.of([msg])
        return Sample(msg.round, np.array([j], np.int64), sent, msgs, None, env)

    def _checked_inbox(self, inbox: dict[int, Sample[Messages]]) -> dict[int, Sample[Messages]]:
        if self.signer is not None:
            self._check_inbox(inbox)
        return inbox

    def _heard_own(self, out: Round) -> Messages:
        return out.said

    def _core_step(self, heard: Bools, msgs: Messages, changed: Ints) -> Round:
        return self.nodes.step_held(Inbox(heard, msgs), changed)

    def _stepped(self, rnd: int, out: Round) -> None:
        refuted, theta_refuted = int(out.refuted.sum()), int(out.theta_refuted.sum())
        if refuted:  # offers whose claimed class a receiver's own readings refute (witness.py)
            self.bad["class_witness"] += refuted
        if theta_refuted:  # ... or whose theta_d
            self.bad["theta_witness"] += theta_refuted
        if self.signer is None:
            return
        nodes = self.nodes
        last = self._said.get(rnd - 1)
        if last is None or not np.array_equal(last.ids, nodes.ids) or np.any(last.said.differs(out.said)):
            self._said_version += 1
        self._said = {r: v for r, v in self._said.items() if r > rnd - _OWN_ROUNDS}
        self._said[rnd] = _Said(nodes.ids, out.said, out.next_hop, self._said_version)

    def _run_payload(self, rnd: int, rows: Ints, sent: Bools, out: Round) -> bytes:
        run = slice(int(rows[0]), int(rows[-1]) + 1)  # (consecutive positions: views, not copies)
        ids, said, nxt = self.nodes.ids[run], out.said.take(run), out.next_hop[run]
        pick, base = self._outboxes.rows(rnd, rows, ids, sent[run], said, nxt, self.nodes.touched)
        shown = sent[rows]
        if pick is not None:  # a delta batch: the rows that changed since they were last sent
            rows, ids, said, shown = rows[pick], ids[pick], said.take(pick), np.ones(len(pick), bool)
        if self.signer is None:
            return encode_batch(rnd, ids, shown, said, base=base)
        evidence = self._evidence(rnd, rows, out)
        return encode_batch(rnd, ids, shown, said, evidence, self.signer.sign_batch, base)

    def _report_rows(self, out: Round) -> ReportRows:
        said = out.said
        return ReportRows(said.cls, out.gamma, said.theta, said.cost, out.next_hop, out.hops, said.seq,
                           said.request, None)  # fmt: skip

    def _report_of(self, out: Round, k: int, rnd: int) -> NodeReport:
        return out.report(self.nodes, k, rnd)

    # --- signed mode ----------------------------------------------------------------------------------

    def _check_inbox(self, inbox: dict[int, Sample]) -> None:
        """Check the claims of every new sample of the round's inbox before any is held: a claim
        through a robot of a third process is checked against what was held from it until now."""
        for src, sample in list(inbox.items()):
            seen = self._checked.get(src)
            if seen is not None and seen[0] is sample:
                inbox[src] = seen[1]
                continue
            came = sample
            if sample.batch is not None:
                again = self._refused.pop(src, None)
                if again is not None and sample.base is not None:
                    # rows refused before and not carried again: checked again, as a full batch has them
                    sample = merged(again._replace(base=sample.base), sample)
                assert sample.batch is not None
                self._check_batch(src, sample, sample.batch)
            elif sample.envelope is not None:
                self._check_lone(sample, sample.envelope)
            self._checked[src] = (came, sample)
            inbox[src] = sample
        if self._held_before_version != self._held.version:
            self._held_before, self._held_before_version = self._held.msgs.copy(), self._held.version

    def _refuse(self, sample: Sample, rows: Ints, codes: Codes, src: int | None = None) -> None:
        """Rows refused (a verdict other than admitted) offer no route; counted by reason. Those of a
        source's batch are kept as they came, to be checked again with its next delta."""
        bad = codes != ADMITTED
        if not np.any(bad):
            return
        if src is not None and sample.batch is not None and sample.batch.evidence is not None:
            self._refused[src] = _rows_of(sample, rows[bad])
        for code, n in enumerate(np.bincount(codes[bad], minlength=len(VERDICTS)).tolist()):
            if n:
                self.bad[str(VERDICTS[code])] += n
        at = rows[bad]
        sample.msgs.cost[at], sample.msgs.hops[at] = np.nan, 0

    def _check_lone(self, sample: Sample, env: Envelope) -> None:
        signer = self.signer
        assert signer is not None
        claim, proof = env.advert, env.proof
        if proof is None or claim.next_hop is None or claim.msg.cost is None:
            reason = check_claim(claim, None, signer.reader.goal)
        else:
            reason = self._carried(claim, proof)
        self._refuse(sample, np.zeros(1, np.int64), np.array([VERDICTS.index(reason)], np.int8))

    def _proof_genuine(self, proof: Proof, j: int) -> bool:
        """Is proof robot j's signed core? Held directly from j (its own key), or verified."""
        held = self._relay.get(j)
        assert self.signer is not None
        return (held is not None and held.core == proof.core) or self.signer.reader.verifier.core_ok(proof, j)

    def _check_batch(self, src: int, sample: Sample, batch: StateBatch) -> None:
        """The claims of the rows this process's robots hear (agent/core/paper/batch_evidence.py), each by
        where its next hop is: a robot alone (the proof the row carries), here (this process's own
        rows of the round before the batch's, the one before, or its own), the row's own signer (vouched), a
        third process whose rows are held (those, as held over the last two rounds); else the
        sender's signed word."""
        assert batch.evidence is not None
        ev, held = batch.evidence, self._held
        rows = np.flatnonzero(sample.sent & _lookup(self._hears, sample.ids))
        if not len(rows):
            return
        m, n, rnd = sample.msgs, len(rows), sample.round
        nxt = ev.next_hop[rows]
        claims = Claims(
            sample.ids[rows], np.full(n, rnd, np.int64), m.cost[rows], m.hops[rows], m.seq[rows], nxt
        )
        # The same claims against the same proofs as the source's last batch (a quiet swarm): the same
        # verdicts, without working them out again.
        basis = (*(self._said[r].version if r in self._said else -1 for r in (rnd - 1, rnd - 2, rnd)),
                 held.version, self._held_before_version, self._route_version)  # fmt: skip
        last = self._verdicts.get(src)
        if last is not None and last.holds(basis, rows, claims, ev):
            self._refuse(sample, rows, last.codes, src)
            return
        codes = self._verdicts_of(sample, rows, claims, ev)
        self._verdicts[src] = _Verdicts(basis, rows, claims, ev.proofs, codes)
        self._refuse(sample, rows, codes, src)

    def _verdicts_of(self, sample: Sample, rows: Ints, claims: Claims, ev: Evidence) -> Codes:
        signer = self.signer
        assert signer is not None
        reader, held, rnd, n, nxt = signer.reader, self._held, sample.round, len(rows), claims.next_hop
        carried = np.zeros(n, bool)
        if ev.proofs:
            carried = np.isin(claims.sender, np.fromiter(ev.proofs, np.int64, len(ev.proofs)))
        kinds = self._kinds(int(reader.signer_of(claims.sender[:1])[0]))
        kind = kinds[np.where((nxt >= 0) & (nxt < len(kinds) - 1), nxt, len(kinds) - 1)]
        own, alone = ~carried & (kind == _OWN), ~carried & (kind == _ALONE)
        third = ~carried & (kind == _OTHER) & _lookup(held.heard, nxt)
        proofs = no_proofs(n)
        self._own_proofs(proofs, claims, own, rnd - 1)
        _held_proofs(proofs, claims, third, held.msgs)
        codes = check_claims(claims, proofs, reader.goal)
        codes[~(carried | own | alone | third) & (codes == _NO_PROOF)] = ADMITTED  # vouched, or its word
        retry = (own | third) & (codes != ADMITTED)
        if np.any(retry):  # a claim that used a row a round older
            proofs = no_proofs(n)
            self._own_proofs(proofs, claims, own & retry, rnd - 2)
            _held_proofs(proofs, claims, third & retry, self._held_before)
            codes[retry & (check_claims(claims, proofs, reader.goal) == ADMITTED)] = ADMITTED
        retry = own & (codes != ADMITTED)
        if np.any(retry):  # ... or this process's row of the claim's own round: it ran ahead (a lost
            proofs = no_proofs(n)  # batch), and the source's synchronizer took its oldest later one
            self._own_proofs(proofs, claims, retry, rnd)
            codes[retry & (check_claims(claims, proofs, reader.goal) == ADMITTED)] = ADMITTED
        for e in np.flatnonzero(carried).tolist():
            i = int(claims.sender[e])
            claim = Advert(i, sample.msgs.message(int(rows[e]), rnd), int(nxt[e]), frozenset())
            codes[e] = VERDICTS.index(self._carried(claim, Proof(*ev.proofs[i])))
        return codes

    def _kinds(self, source: int) -> Kinds:
        """By robot id, where a claim routed through it finds its proof, for the claims of signer
        `source`'s batches: hosted here (_OWN) before the source's own signer (_SAME) before a robot
        alone (_ALONE); _OTHER for the rest, and in the last entry for an id past the others or none.
        Worked out once per route and source, not per batch."""
        key = (self._route_version, source)
        if self._kinds_of[0] != key:
            assert self.signer is not None
            reader = self.signer.reader
            # an id the roster does not know has signer -1: the source's own if its signer is unknown
            out: Kinds = np.full(
                max(len(reader.signer_ix), len(self._hosts)) + 1, _SAME if source < 0 else _OTHER, np.int8
            )
            out[: len(reader.signer_ix)] = _OTHER
            out[: len(reader.alone)][reader.alone] = _ALONE
            out[: len(reader.signer_ix)][reader.signer_ix == source] = _SAME
            out[: len(self._hosts)][self._hosts] = _OWN
            self._kinds_of = (key, out)
        return self._kinds_of[1]

    def _own_proofs(self, proofs: Proofs, claims: Claims, mask: Bools, rnd: int) -> None:
        """This process's own rows of round rnd as the proofs of the claims `mask` routed through them."""
        said_of = self._said.get(rnd)
        if said_of is None or not len(said_of.ids) or not len(self._edge_keys) or not np.any(mask):
            return
        ids, said = said_of.ids, said_of.said
        sub = np.flatnonzero(mask)
        nxt = claims.next_hop[sub]
        pos = np.clip(np.searchsorted(ids, nxt), 0, len(ids) - 1)
        keys = nxt * _SPAN + claims.sender[sub]
        at = np.clip(np.searchsorted(self._edge_keys, keys), 0, len(self._edge_keys) - 1)
        proofs.present[sub], proofs.sender[sub], proofs.round[sub] = ids[pos] == nxt, nxt, rnd
        proofs.cost[sub], proofs.hops[sub], proofs.seq[sub] = said.cost[pos], said.hops[pos], said.seq[pos]
        proofs.hears[sub] = self._edge_keys[at] == keys

    def _carried(self, claim: Advert, proof: Proof) -> str | None:
        """check_claim on the proof a claim carries, then (only if it passes) its signature."""
        signer = self.signer
        assert signer is not None and claim.next_hop is not None
        try:
            evidence = signer.reader.verifier.proof_advert(proof, claim)
        except WireError:
            return "proof_malformed"
        reason = check_claim(claim, evidence, signer.reader.goal)
        if reason is None and not self._proof_genuine(proof, claim.next_hop):
            return "proof_signature"
        return reason

    def _relay_from(self, sample: Sample) -> None:
        """Keep the signed cores of what is now held, for the proofs of the rows routed through them."""
        if sample.envelope is not None:
            env = sample.envelope
            self._relay[env.advert.sender] = Proof(env.core, env.sig)
        elif sample.batch is not None and self._singles and self.signer is not None:
            for rid, (core, sig, _) in self.signer.reader.certs(sample.batch).items():
                self._relay[rid] = Proof(core, sig)

    def _evidence(self, rnd: int, rows: Ints, out: Round) -> Evidence:
        """A batch's evidence: its rows' next hops, the tokens of their seqs, the cores of the robots
        alone they route through, and the certs of its rows that robots alone hear."""
        signer = self.signer
        assert signer is not None
        nxt, seq, ids = out.next_hop[rows], out.said.seq[rows], self.nodes.ids[rows]
        tokens = signer.tokens(seq)
        proofs: dict[int, tuple[bytes, bytes]] = {}
        for k in np.flatnonzero(np.isin(nxt, self._lone) if len(self._lone) else []).tolist():
            relay = self._relay.get(int(nxt[k]))
            if relay is not None:
                proofs[int(ids[k])] = (relay.core, relay.sig)
        cert_rows = self._cert_rows  # none where no robot alone hears this process's robots
        certs: list[tuple[bytes, bytes]] = (
            [self._signed_core(int(k), rnd, out) for k in cert_rows[np.isin(cert_rows, rows)].tolist()]
            if len(cert_rows)
            else []
        )
        return Evidence(nxt, [(t.seq, t.sig) for t in tokens], proofs, certs)

    def _signed_core(self, k: int, rnd: int, out: Round) -> Proof:
        """Robot k's round signed on its own (a cert; a robot alone's core)."""
        assert self.signer is not None
        msg = out.said.message(k, rnd)
        j = int(out.next_hop[k])
        core = encode_core(
            int(self.nodes.ids[k]), encode(msg), None if j == NONE else j, self.nodes.neighbors_of(k)
        )
        return self.signer.sign_core(core)

    def _lone_payload(self, k: int, rnd: int, out: Round) -> bytes:
        msg = out.said.message(k, rnd)
        signer = self.signer
        if signer is None:
            return encode(msg)
        token = signer.token(msg.seq) if msg.seq > 0 else None
        j = int(out.next_hop[k])
        return encode_envelope(
            self._signed_core(k, rnd, out), token, None if j == NONE else self._proof_for(j, rnd)
        )

    def _proof_for(self, j: int, rnd: int) -> Proof | None:
        """The signed core of next hop j that this round used: this process's own of the round
        before, or the one held from another."""
        said_of = self._said.get(rnd - 1)
        if said_of is not None and j in self._own:
            ids, said, nxt = said_of.ids, said_of.said, said_of.next_hop
            k = int(np.searchsorted(ids, j))
            try:
                now = self.nodes.position(j)  # (a robot that left since has no reading to name)
            except KeyError:
                return None
            if k < len(ids) and ids[k] == j:
                h = int(nxt[k])
                core = encode_core(j, encode(said.message(k, rnd - 1)), None if h == NONE else h,
                                   self.nodes.neighbors_of(now))  # fmt: skip
                assert self.signer is not None
                return self.signer.sign_core(core)
        return self._relay.get(j)


_SPAN = np.int64(1) << 32  # (robot id, neighbour id) as one int64 key: ids are below 2**32


_OWN_ROUNDS = 3  # rounds of this process's own rows kept: a neighbour's claim of round r used r-1, r-2 or r


_NO_PROOF = REASONS.index("no_proof")
_OTHER, _OWN, _SAME, _ALONE = 0, 1, 2, 3  # PackedAgents._kinds
Kinds = np.ndarray  # int8 by robot id


VERDICTS = (
    *REASONS,
    "proof_malformed",
    "proof_signature",
)  # a row's verdict by code: the claim rule's, then ours


class _Said(NamedTuple):
    """This process's rows of one round."""

    ids: Ints
    said: Messages
    next_hop: Ints
    version: int  # PackedAgents._said_version: equal versions, equal rows


class _Verdicts(NamedTuple):
    """The verdicts on one source's batch, and what they were worked out on."""

    basis: tuple[int, ...]  # versions of the own rows, held rows and edges used
    rows: Ints
    claims: Claims
    proofs: dict[int, tuple[bytes, bytes]]
    codes: Codes

    def holds(self, basis: tuple[int, ...], rows: Ints, claims: Claims, ev: Evidence) -> bool:
        """Do these verdicts stand for these claims? (A claim's round only moves its window, which
        moves its proofs' with it.)"""
        a, b = self.claims, claims
        return (
            basis == self.basis
            and np.array_equal(rows, self.rows)
            and np.array_equal(a.sender, b.sender)
            and bool(np.all(same_floats(a.cost, b.cost)))
            and np.array_equal(a.hops, b.hops)
            and np.array_equal(a.seq, b.seq)
            and np.array_equal(a.next_hop, b.next_hop)
            and ev.proofs == self.proofs
        )


def _rows_of(sample: Sample, at: Ints) -> Sample:
    """Rows `at` of a signed batch's sample, as a sample of their own (copies: the rows are refused next)."""
    batch = sample.batch
    assert batch is not None and batch.evidence is not None
    ids, ev = sample.ids[at], batch.evidence
    proofs = {rid: ev.proofs[rid] for rid in ids.tolist() if rid in ev.proofs}
    evidence = Evidence(ev.next_hop[at], [], proofs, [])
    return Sample(
        sample.round, ids, sample.sent[at], sample.msgs.take(at), batch._replace(ids=ids, evidence=evidence)
    )


def _mask(ids: Iterable[int]) -> Bools:
    """A lookup table by robot id: True for `ids`."""
    ids = np.fromiter(ids, np.int64)
    out = np.zeros(int(ids.max()) + 1 if len(ids) else 0, bool)
    out[ids] = True
    return out


def _lookup(mask: Bools, ids: Ints) -> Bools:
    """mask[ids], False for an id beyond it or none (-1)."""
    inside = (ids >= 0) & (ids < len(mask))
    out: Bools = inside.copy()
    out[inside] = mask[ids[inside]]
    return out


def _held_proofs(proofs: Proofs, claims: Claims, mask: Bools, held: Messages) -> None:
    """Rows held from a third process as the proofs of the claims `mask` routed through them: of the
    round before the claim's, as far as this process knows (held within the last two rounds), and
    whom they hear is not known there (a documented limit)."""
    sub = np.flatnonzero(mask & (claims.next_hop < len(held.cost)))
    nxt = claims.next_hop[sub]
    proofs.present[sub], proofs.sender[sub], proofs.round[sub] = True, nxt, claims.round[sub] - 1
    proofs.cost[sub], proofs.hops[sub], proofs.seq[sub] = held.cost[nxt], held.hops[nxt], held.seq[nxt]
    proofs.hears[sub] = True
