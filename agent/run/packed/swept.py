"""The swept model's robots of one packed process (agent/run/packed/loop.py): BatchSwept, per heading
bin, the beams in every row (batches of versions 10 and 11, delta batches as the paper's:
agent/run/packed/delta.py). Signed swept batches are signed and tokened like the paper's, and are their
signer's word; the envelope of a robot that speaks alone on its own key has each claimed bin screened
with the swept claim rule (agent/signing/swept.py, docs/security.md)."""

from __future__ import annotations

import contextlib
from functools import partial

import numpy as np

from agent.core.columns import NONE, Bools, Floats, Ints
from agent.core.models import model_of
from agent.core.routes import Rule
from agent.core.swept import wire as swept_wire
from agent.core.swept.batch import BatchSwept
from agent.core.swept.batch_wire import decode_swept_batch, encode_swept_batch, on_the_wire
from agent.core.swept.columns import SweptColumns, SweptInbox, SweptRound
from agent.core.swept.evidence import screened
from agent.core.swept.node import SweptMessage, SweptReport
from agent.core.swept.report import Bins
from agent.core.types import Mission
from agent.core.wire import WireError
from agent.interfaces import Run
from agent.run.agent import UnfitMission
from agent.run.packed.held import Held, Sample
from agent.run.packed.loop import Packed
from agent.run.packed.reports import ReportRows
from agent.signing.envelope import Proof
from agent.signing.swept import (
    SweptEnvelope,
    encode_swept_core,
    encode_swept_envelope,
    open_batch,
    open_envelope,
    parse_swept_core,
    verdicts_of,
)


class PackedSwept(Packed[BatchSwept, SweptColumns, SweptRound]):
    """The swept model's robots of one process (BatchSwept): per heading bin, the beams in every row.
    Signed mode signs and tokens the batches and envelopes as the paper's; no claim is screened."""

    def _begin(self, ids: list[int], mission: Mission) -> tuple[BatchSwept, Held[SweptColumns]]:
        self._cert_rows: Ints = np.zeros(0, np.int64)  # signed: positions of hosted robots a lone one hears
        self._relay: dict[int, Proof] = {}  # signed: remote robot -> its latest signed core (envelope, cert)
        nodes = model_of(mission).batch(ids, mission)
        # every robot scans with the same beams: nodes.beams is known once the readings are
        return nodes, Held(lambda n: SweptColumns.empty(n, nodes.beams))

    def _check_fit(self) -> None:
        self.nodes.edges()  # built from the readings: their beams
        if not self.nodes.beams:  # as a robot alone refuses it (agent/run/agent.py)
            ids = self.nodes.ids
            raise UnfitMission(
                f"robots {ids[0]}..{ids[-1]}: the mission plans with the swept model, which needs a range "
                "scan, and these robots' readings have none (docs/scenario-format.md, the scenario's scan)"
            )
        # The moves between robots of this process follow from their readings: priced before the
        # process is ready, not in its first rounds, where every other process would wait for them.
        self.nodes.warm_local()

    def _batch_sample(self, run: Run, payload: bytes) -> Sample[SweptColumns] | None:
        reader = None if self.signer is None else self.signer.reader
        batch = self._open(
            payload, run, decode_swept_batch, None if reader is None else partial(open_batch, reader)
        )
        if batch is None:
            return None
        if self._routed and batch.msgs.beams != self.nodes.beams:
            self.bad["batch_beams"] += 1  # another scanner: its beams are not points here
            return None
        for core, sig in batch.certs or ():  # what a robot here that speaks alone relays as proofs
            with contextlib.suppress(WireError):
                self._relay[parse_swept_core(core)[0]] = Proof(core, sig)
        return Sample(batch.round, batch.ids, batch.sent, batch.msgs, None, None, batch.base)

    def _state_sample(self, j: int, payload: bytes) -> Sample[SweptColumns] | None:
        near_round, seq = self.sync.near_round, self._near_seq()
        try:
            if self.signer is None:
                msg = swept_wire.decode(payload, near_round, seq)
            else:
                reader = self.signer.reader
                env = open_envelope(reader.verifier, payload, j, near_round, seq)
                msg = env.msg
                if env.token is not None:
                    reader.take_token(env.token)
                if reader.is_alone(j):
                    msg = self._screened(j, env)
                self._relay[j] = Proof(env.core, env.sig)
        except WireError as exc:
            self.bad[exc.reason] += 1
            return None
        msgs, sent = SweptColumns.of([msg])
        return Sample(msg.round, np.array([j], np.int64), sent, msgs)

    def _screened(self, j: int, env: SweptEnvelope) -> SweptMessage:
        """A lone robot's message with the bins the claim rule refuses (by value, or for a proof that does
        not verify) without a route, counted by reason."""
        assert self.signer is not None
        reader, mission = self.signer.reader, self.nodes.mission
        verdicts, proofs = verdicts_of(env, j, reader.goal, mission.cost, self.nodes.rule is Rule.FEASIBLE)
        if j != reader.goal:
            bad = {k for k, (a, p) in proofs.items() if not reader.verifier.core_ok(p, a.sender)}
            if bad:
                verdicts = tuple(
                    "proof_signature" if v is None and n is not None and n[0] in bad else v
                    for v, n in zip(verdicts, env.nexts, strict=True)
                )
        self.bad.update(v for v in verdicts if v is not None)
        return screened(env.msg, verdicts)

    def _route_signed(self, heard: set[int], lone: Ints) -> None:
        owner, nbr = self.nodes.edges()
        self._cert_rows = np.unique(owner[np.isin(nbr, lone)])

    def _signed_core(self, k: int, rnd: int, out: SweptRound) -> tuple[bytes, bytes]:
        """Robot k's round signed on its own: a cert, or the core of its envelope when it speaks alone."""
        assert self.signer is not None
        msg = out.said.message(k, rnd)
        nexts = out.report(self.nodes, k, rnd).next
        core = encode_swept_core(
            int(self.nodes.ids[k]), swept_wire.encode(msg), nexts, self.nodes.reading_of(k).neighbors
        )
        signed = self.signer.sign_core(core)
        return signed.core, signed.sig

    def _checked_inbox(self, inbox: dict[int, Sample[SweptColumns]]) -> dict[int, Sample[SweptColumns]]:
        # a sample taken before the readings (beams unknown then) of another scanner is not held
        beams = self.nodes.beams
        return {src: sample for src, sample in inbox.items() if sample.msgs.beams == beams}

    def _heard_own(self, out: SweptRound) -> SweptColumns:
        said = out.said
        costs, hops = on_the_wire(said.costs, said.hops)
        return SweptColumns(costs, hops, said.seq, said.request, said.scan)

    def _core_step(self, heard: Bools, msgs: SweptColumns, changed: Ints) -> SweptRound:
        return self.nodes.step_held(SweptInbox(heard, msgs), changed)

    def _run_payload(self, rnd: int, rows: Ints, sent: Bools, out: SweptRound) -> bytes:
        run = slice(int(rows[0]), int(rows[-1]) + 1)  # (consecutive positions: views, not copies)
        ids, said, shown = self.nodes.ids[run], out.said.take(run), sent[run]
        # (the rows carry no next states)
        pick, base = self._outboxes.rows(rnd, rows, ids, shown, said, None, self.nodes.touched)
        if pick is not None:  # a delta batch: the rows that changed since they were last sent
            rows, ids, said, shown = rows[pick], ids[pick], said.take(pick), np.ones(len(pick), bool)
        if self.signer is None:
            return encode_swept_batch(rnd, ids, shown, said, base=base)
        tokens = [(t.seq, t.sig) for t in self.signer.tokens(said.seq)]
        # the certs of the rows sent (those robots alone hear are in every batch: Outboxes.always)
        cert_rows = self._cert_rows[np.isin(self._cert_rows, rows)].tolist()
        certs = [self._signed_core(int(k), rnd, out) for k in cert_rows if sent[k]]
        return encode_swept_batch(rnd, ids, shown, said, tokens, self.signer.sign_batch, certs, base)

    def _lone_payload(self, k: int, rnd: int, out: SweptRound) -> bytes:
        msg = out.said.message(k, rnd)
        state = swept_wire.encode(msg)
        signer = self.signer
        if signer is None:
            return state
        token = signer.token(msg.seq) if msg.seq > 0 else None
        # a robot whose signer hosts it alone is screened: its proofs, the latest held of its next robots
        named = sorted({int(j) for j in out.next_id[k].tolist() if j != NONE})
        proofs = [p for j in named if (p := self._relay.get(j)) is not None]
        return encode_swept_envelope(Proof(*self._signed_core(k, rnd, out)), token, proofs)

    def _report_rows(self, out: SweptRound) -> ReportRows:
        said = out.said
        hops = np.where(np.isnan(said.costs), NONE, said.hops)
        best, routed = best_bins(said.costs, hops)
        rows = np.arange(len(best))
        return ReportRows(
            out.cls, out.gamma, out.theta_d,
            np.where(routed, said.costs[rows, best], np.nan),
            np.where(routed, out.next_id[rows, best], NONE),
            np.where(routed, hops[rows, best], NONE),
            said.seq, said.request, Bins(said.costs, out.next_id, out.next_bin, hops),
        )  # fmt: skip

    def _report_of(self, out: SweptRound, k: int, rnd: int) -> SweptReport:
        return out.report(self.nodes, k, rnd)


def best_bins(costs: Floats, hops: Ints) -> tuple[Ints, Bools]:
    """Per robot, SweptReport.node_report's bin: the lowest cost, then the fewest hops, then the lowest
    bin; and whether it has a route at all. costs (n, BINS), NaN: none."""
    c = np.where(np.isnan(costs), np.inf, costs)
    low = c.min(axis=1, initial=np.inf, keepdims=True)
    tied = np.where(c == low, hops, np.iinfo(np.int64).max)
    best: Ints = np.argmin(tied, axis=1)  # the first of the fewest hops: the lowest bin
    routed: Bools = np.isfinite(low[:, 0])
    return best, routed
