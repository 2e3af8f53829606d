"""What a packed process holds of the robots it hears: a source's Sample of one round, and the Held
table of every heard robot's newest message (columns, by robot id) that the batch core steps on."""

from __future__ import annotations

from collections.abc import Callable
from typing import Generic, NamedTuple, TypeVar

import numpy as np

from agent.core.columns import Bools, Columns, Ints, union_rows
from agent.core.paper.batch_wire import Evidence, StateBatch
from agent.signing.envelope import Envelope

C = TypeVar("C", bound=Columns)  # what robots say, as columns (the model's)


class Sample(NamedTuple, Generic[C]):
    """One source's messages of one round: a batch, or a lone robot's message as a batch of one."""

    round: int
    ids: Ints
    sent: Bools
    msgs: C
    batch: StateBatch | None = None  # signed mode, paper model: the checked batch it came in
    envelope: Envelope | None = None  # signed mode, paper model: the lone robot's envelope
    base: int | None = None  # a delta (agent/run/packed/delta.py): the round its rows follow


class Held(Generic[C]):
    """The newest message this process holds from every robot it hears, by robot id (columns), and
    which robots' rows changed since the last round took them (step_held of the batch core)."""

    def __init__(self, empty: Callable[[int], C]) -> None:
        self._empty: Callable[[int], C] = empty  # columns of n rows that hold nothing
        self.heard: Bools = np.zeros(0, bool)
        self.msgs: C = empty(0)
        self._changed: list[Ints] = []
        self.version = 0  # counts the changes of what is held
        self._own: tuple[Ints, Bools] | None = None  # (ids, sent) of the last put_own

    def _fit(self, top: int) -> None:
        n = len(self.heard)
        if top < n:
            return
        size = max(top + 1, 2 * n)
        grown = self._empty(size)
        if n:
            grown.put(slice(0, n), self.msgs)
        heard = np.zeros(size, bool)
        heard[:n] = self.heard
        self.heard, self.msgs = heard, grown

    def put(self, ids: Ints, sent: Bools, msgs: C, maybe: Ints | None = None) -> None:
        """The rows `sent` of robots `ids` (ascending) are held; `maybe`: the positions of the only
        rows that may differ from what is held for them (None: any), the caller knowing the others are."""
        if len(ids) == 0:
            return
        self._fit(int(ids[-1]))
        rows = np.flatnonzero(sent) if maybe is None else maybe[sent[maybe]]
        at = ids[rows]
        new = msgs.take(rows)
        moved = ~self.heard[at] | self.msgs.take(at).differs(new)
        if np.any(moved):
            self._changed.append(at[moved])
            self.version += 1
        self.heard[at] = True
        self.msgs.put(at, new)

    def put_own(self, ids: Ints, sent: Bools, msgs: C, touched: Ints | None) -> None:
        """The process's own rows of the round before (`put`), every round; `touched`: the rows that
        may differ from those of the last put_own (the batch core's, agent/core/columns.py Hosted; None:
        any). Only those, and those not sent then (what is held of them may be older), are compared."""
        own = self._own
        maybe = None
        if touched is not None and own is not None and own[0] is ids:  # (the same robots: the same array)
            maybe = touched if own[1].all() else union_rows(len(ids), touched, np.flatnonzero(~own[1]))
        self.put(ids, sent, msgs, maybe)
        self._own = (ids, sent)

    def clear(self, ids: Ints) -> None:
        self._own = None  # (own rows are cleared only with the robot: the hint then starts again)
        ids = ids[ids < len(self.heard)]
        self._changed.append(ids[self.heard[ids]])
        self.version += 1
        self.heard[ids] = False

    def table(self, top: int) -> tuple[Bools, C, Ints]:
        """Everything held, by robot id (at least up to `top`): whether heard and what, and the robots
        whose rows changed since the last call."""
        self._fit(top)
        changed = np.concatenate(self._changed) if self._changed else np.zeros(0, np.int64)
        self._changed = []
        return self.heard, self.msgs, changed


def merged_batch(
    a: StateBatch, b: StateBatch, ids: Ints, keep: Ints, ia: Ints, ib: Ints, b_sent: Bools
) -> StateBatch:
    """The evidence of two signed batches as one over `ids`: a's rows `keep` (at ia), b's wherever
    b sent the row (agent/run/packed/delta.py merged)."""
    ea, eb = a.evidence, b.evidence
    assert ea is not None and eb is not None
    nxt = np.full(len(ids), -1, np.int64)
    nxt[ia] = ea.next_hop[keep]
    nxt[ib[b_sent]] = eb.next_hop[b_sent]
    fresh = set(b.ids[b_sent].tolist())
    kept = set(a.ids[keep].tolist()) - fresh
    proofs = {rid: p for rid, p in ea.proofs.items() if rid in kept} | {
        rid: p for rid, p in eb.proofs.items() if rid in fresh
    }
    certs = [*ea.certs, *eb.certs]  # a robot's last cert wins (BatchReader.certs)
    evidence = Evidence(nxt, [*ea.tokens, *eb.tokens], proofs, certs)
    return b._replace(ids=ids, evidence=evidence, base=None if b.base is None else a.base)
