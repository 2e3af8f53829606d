"""The swept model's signed state as an observer reads it (deploy/observe/signed/state.py): per heading
bin, a robot alone's costs, hops and next states (its envelope's core), a packed process's costs and
hops (its batches name no next states), and the reports' bins. Class and theta_d are worked out from
the beams there, and are not compared."""

from __future__ import annotations

import numpy as np

from agent.core.swept.node import SweptReport
from agent.core.swept.place import BINS
from agent.core.swept.wire import MAX_HOPS
from agent.protocol.report_batch import ReportBatch
from agent.protocol.reports import Report
from agent.signing.batches import BatchReader
from agent.signing.envelope import Proof
from agent.signing.swept import open_batch, open_envelope
from agent.signing.verifier import Verifier
from deploy.observe.signed.state import UNKNOWN, Batch, Columns, Row, row

_NEXT = 16  # a next state (robot, bin) as robot * 16 + bin: BINS < 16


def _nexts(nexts: tuple[tuple[int, int] | None, ...]) -> tuple[int, ...]:
    return tuple(-1 if n is None else n[0] * _NEXT + n[1] for n in nexts)


class SweptState:
    width = BINS
    cap = MAX_HOPS  # the swept message's and batch's uint16

    def lone(self, verifier: Verifier, payload: bytes, rid: int, near: int) -> tuple[int, Row, Proof]:
        env = open_envelope(verifier, payload, rid, near)
        m = env.msg
        return m.round, row(m.costs, _nexts(env.nexts), m.hops, -1, None, MAX_HOPS), Proof(env.core, env.sig)

    def batch(self, reader: BatchReader, payload: bytes, run: tuple[int, int]) -> Batch:
        b, _ = open_batch(reader, payload, run)
        k = np.flatnonzero(b.sent)
        n = len(k)
        cols = (
            b.msgs.costs[k],
            np.full((n, BINS), UNKNOWN),
            b.msgs.hops[k],
            np.full(n, -1),
            np.full(n, np.nan),
        )
        return Batch(b.round, None, b.ids[k], cols, b.ids)  # always full

    def report(self, rep: Report) -> Row | None:
        p = rep.plan
        if type(p) is not SweptReport:
            return None
        hops = tuple(-1 if h is None else h for h in p.hops)
        return row(p.costs, _nexts(p.next), hops, -1, None, MAX_HOPS)

    def report_rows(self, batch: ReportBatch, take: int) -> Columns | None:
        if batch.plan is None:
            return None
        sc, sn, sk, sh = (c[:take] for c in batch.plan)
        return sc, np.where(sn < 0, -1, sn * _NEXT + sk), sh, np.full(take, -1), np.full(take, np.nan)


SWEPT_STATE = SweptState()
