"""A packed process's own losses: which of its robots' messages a round sends (`drawn_sends`), and the
changes that reach the neighbours late: a robot whose own message was lost counts as changed in every
round until it is delivered, and in that round.

A packed process's lost message (fault injection, `sent` 0) leaves its receivers holding the one
before, and they step on it. The judge (sim_world/convergence.py) waits QUIET_ROUNDS rounds past a
robot's last change; a change lost that many times in a row would pass unseen, and the swarm would
count as settled while its neighbours still stood on the older message (a 24-robot run at loss 0.2
once ended with one robot's cost 0.05 above the reference). So a robot is not quiet while its
receivers hold another message than its own: it owes a delivery from the round a message of it that
differed from the last one it delivered was lost, to the round one is delivered, and the quiet
rounds count from there, when its neighbours step on it, as without loss.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Mapping
from typing import Generic, TypeVar

import numpy as np

from agent.core.columns import Bools, Columns, Ints
from agent.run.loss import MessageLoss

C = TypeVar("C", bound=Columns)


class LateChanges(Generic[C]):
    """Per hosted robot: the last message it delivered, and whether it owes one that differs."""

    def __init__(self) -> None:
        self._ids: Ints = np.zeros(0, np.int64)
        self._delivered: C | None = None  # None: every message so far was delivered
        self._owed: Bools = np.zeros(0, bool)

    def late(
        self, ids: Ints, sent: Bools, said_now: Callable[[], C], said_before: Callable[[], C | None]
    ) -> Bools | None:
        """Rows (by position in `ids`) that owe a delivery or made one they owed this round: they count
        as changed now; None: no row. `said_now()`: this round's messages; `said_before()`: the previous round's, all
        delivered, by the same positions (None: the hosted robots changed since), asked only when the
        first loss comes."""
        if self._delivered is None:
            if bool(sent.all()):
                return None  # nothing lost, nothing owed: the common case costs nothing
            before = said_before()
            said = said_now()
            self._start(ids, said if before is None else before)
        else:
            said = said_now()
            if not np.array_equal(ids, self._ids):
                self._realign(ids, said)
        assert self._delivered is not None
        self._owed |= ~sent & self._delivered.differs(said)
        late = self._owed.copy()
        rows = np.flatnonzero(sent)
        self._delivered.put(rows, said.take(rows))
        self._owed &= ~sent
        if not self._owed.any() and bool(sent.all()):
            self._delivered = None  # all delivered again: back to costing nothing
        return late if late.any() else None

    def _start(self, ids: Ints, delivered: C) -> None:
        self._ids, self._delivered = ids.copy(), delivered.copy()
        self._owed = np.zeros(len(ids), bool)

    def _realign(self, ids: Ints, said: C) -> None:
        """The hosted robots changed: those that stay keep what they delivered and owe; a new one
        starts from its own message (its first round counts as a change anyway)."""
        assert self._delivered is not None
        old = self._ids
        at = np.minimum(np.searchsorted(old, ids), max(len(old) - 1, 0))
        found = (old[at] == ids) if len(old) else np.zeros(len(ids), bool)
        delivered = said.copy()
        keep = np.flatnonzero(found)
        delivered.put(keep, self._delivered.take(at[keep]))
        owed = np.zeros(len(ids), bool)
        owed[keep] = self._owed[at[keep]]
        self._ids, self._delivered, self._owed = ids.copy(), delivered, owed


def drawn_sends(
    n: int, position: Callable[[int], int], losses: Mapping[int, MessageLoss], hosted: Collection[int]
) -> Bools:
    """Per robot of a packed process, by position (n of them): is its message of this round sent? One
    draw for each hosted robot with a loss model; `position` raises KeyError for a robot not stepped."""
    sent = np.ones(n, bool)
    for rid, loss in losses.items():
        if loss and rid in hosted:
            try:
                k = position(rid)
            except KeyError:
                continue
            if loss.lost():
                sent[k] = False
    return sent
