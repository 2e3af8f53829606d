"""The paper's models' signed state as an observer reads it (deploy/observe/signed/state.py): a robot
alone's envelope (its state message and its core's next hop), a packed process's signed batch (its
rows and their next hops), and the reports, one cost per robot."""

from __future__ import annotations

import numpy as np

from agent.core.paper.wire import MAX_HOPS
from agent.core.types import SafetyClass
from agent.protocol.report_batch import CLASS_CODES, ReportBatch
from agent.protocol.reports import Report
from agent.signing.batches import BatchReader
from agent.signing.envelope import Proof
from agent.signing.verifier import Verifier
from deploy.observe.signed.state import Batch, Columns, Row, row

_CODE = {SafetyClass(c): k for k, c in enumerate(CLASS_CODES)}


def _none(x: int | None) -> int:
    return -1 if x is None else x


class PaperState:
    width = 1
    cap = MAX_HOPS  # the state message's 12 bits

    def lone(self, verifier: Verifier, payload: bytes, rid: int, near: int) -> tuple[int, Row, Proof]:
        env = verifier.open(payload, rid, near)
        m = env.advert.msg
        said = row((m.cost,), (_none(env.advert.next_hop),), (m.hops,), _CODE[m.cls], m.theta_d, MAX_HOPS)
        return m.round, said, Proof(env.core, env.sig)

    def batch(self, reader: BatchReader, payload: bytes, run: tuple[int, int]) -> Batch:
        b, _ = reader.open(payload, run)
        assert b.evidence is not None  # open refuses an unsigned batch
        k = np.flatnonzero(b.sent)
        m = b.msgs
        cols = (m.cost[k], b.evidence.next_hop[k], m.hops[k], m.cls[k], m.theta[k])
        return Batch(b.round, b.base, b.ids[k], cols, b.ids if b.base is None else None)

    def report(self, rep: Report) -> Row | None:
        if rep.plan is not None:  # another model's
            return None
        n = rep.node
        return row((n.cost,), (_none(n.next_hop),), (_none(n.hops),), _CODE[n.cls], n.theta_d, MAX_HOPS)

    def report_rows(self, batch: ReportBatch, take: int) -> Columns | None:
        if batch.form is not None:
            return None
        b = slice(0, take)
        return batch.cost[b], batch.next_hop[b], batch.hops[b], batch.cls[b], batch.theta_d[b]


PAPER_STATE = PaperState()
