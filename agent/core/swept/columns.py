"""What the swept batch core's robots say and hold, as columns: SweptColumns (per robot or per edge,
per heading bin: costs, hops, the seq, the request, the beams), SweptInbox, and a round's SweptRound."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from agent.core.columns import (
    CODE_CLASS,
    NONE,
    Bools,
    Codes,
    Columns,
    Floats,
    Inbox,
    Ints,
    same_floats,
)
from agent.core.swept.node import SweptMessage, SweptReport
from agent.core.swept.place import BINS

if TYPE_CHECKING:  # the batch core builds these
    from agent.core.swept.batch import BatchSwept

Scans = npt.NDArray[np.float32]


@dataclass
class SweptColumns(Columns):
    """SweptMessages without their round, as columns (one row per robot or per edge)."""

    columns = ("costs", "hops", "seq", "request", "scan")

    costs: Floats  # (n, BINS) per own bin; NaN: None
    hops: Ints  # (n, BINS) 0 without a route
    seq: Ints  # (n,)
    request: Bools  # (n,)
    scan: Scans  # (n, beams) [m] the sender's beams, as the wire carries them

    @classmethod
    def empty(cls, n: int, beams: int = 0) -> SweptColumns:
        return cls(
            np.full((n, BINS), np.nan),
            np.zeros((n, BINS), np.int64),
            np.zeros(n, np.int64),
            np.zeros(n, bool),
            np.zeros((n, beams), np.float32),
        )

    @classmethod
    def of(cls, msgs: Sequence[SweptMessage | None], beams: int | None = None) -> tuple[SweptColumns, Bools]:
        """Columns of these messages (None: a row with nothing heard), and which rows hold one.
        `beams` defaults to the messages' (ValueError if they differ)."""
        widths = {len(m.scan) for m in msgs if m is not None}
        if beams is not None:
            widths.add(beams)
        if len(widths) > 1:
            raise ValueError(f"scans of different lengths: {sorted(widths)}")
        out = cls.empty(len(msgs), widths.pop() if widths else 0)
        heard = np.zeros(len(msgs), bool)
        for k, m in enumerate(msgs):
            if m is None:
                continue
            heard[k] = True
            out.costs[k] = [np.nan if c is None else c for c in m.costs]
            out.hops[k] = m.hops
            out.seq[k], out.request[k] = m.seq, m.request
            out.scan[k] = m.scan
        return out, heard

    @property
    def beams(self) -> int:
        return int(self.scan.shape[1])

    def differs(self, other: SweptColumns) -> Bools:
        """Per row: is it another message than `other`'s row (NaN, for None, equal to NaN)?"""
        out: Bools = (
            ~np.all(same_floats(self.costs, other.costs), axis=1)
            | np.any(self.hops != other.hops, axis=1)
            | (self.seq != other.seq)
            | (self.request != other.request)
            | np.any(self.scan != other.scan, axis=1)
        )
        return out

    def message(self, k: int, round_no: int) -> SweptMessage:
        return SweptMessage(
            round_no,
            tuple(None if math.isnan(c) else c for c in self.costs[k].tolist()),
            tuple(self.hops[k].tolist()),
            int(self.seq[k]),
            bool(self.request[k]),
            tuple(self.scan[k].tolist()),
        )


SweptInbox = Inbox[SweptColumns]


@dataclass
class SweptRound:
    """What a round gives for every robot (by position): its reports' fields and its message."""

    said: SweptColumns  # the SweptMessage fields after the round (hops 0 without a route)
    cls: Codes  # (n,) S_CODE / SM_CODE / U_CODE by the swept model
    gamma: Floats  # (n,)
    theta_d: Floats  # (n,) [rad] NaN unless SM
    next_id: Ints  # (n, BINS) the next state's robot; NONE without a route (or at the goal)
    next_bin: Ints  # (n, BINS) the next state's bin; NONE likewise

    def copy(self) -> SweptRound:
        return SweptRound(
            self.said.copy(),
            self.cls.copy(),
            self.gamma.copy(),
            self.theta_d.copy(),
            self.next_id.copy(),
            self.next_bin.copy(),
        )

    def put(self, rows: Ints, sub: SweptRound) -> None:
        """The robots at positions `rows` become `sub`'s, in order."""
        self.said.put(rows, sub.said)
        self.cls[rows], self.gamma[rows], self.theta_d[rows] = sub.cls, sub.gamma, sub.theta_d
        self.next_id[rows], self.next_bin[rows] = sub.next_id, sub.next_bin

    def routed(self) -> Bools:
        """Per robot: does any of its bins have a cost?"""
        out: Bools = ~np.all(np.isnan(self.said.costs), axis=1)
        return out

    def report(self, nodes: BatchSwept, k: int, round_no: int) -> SweptReport:
        """Robot k's SweptReport, as SweptNode.step would give it."""
        m = self.said.message(k, round_no)
        theta = float(self.theta_d[k])
        nxt = tuple(
            None if i == NONE else (i, b)
            for i, b in zip(self.next_id[k].tolist(), self.next_bin[k].tolist(), strict=True)
        )
        return SweptReport(
            int(nodes.ids[k]),
            round_no,
            CODE_CLASS[self.cls[k]],
            float(self.gamma[k]),
            None if math.isnan(theta) else theta,
            m.costs,
            nxt,
            tuple(None if c is None else h for c, h in zip(m.costs, m.hops, strict=True)),
            nodes.neighbors_of(k),
            m.seq,
            m.request,
        )


def swept_inbox_of(nodes: BatchSwept, held: Mapping[int, Mapping[int, SweptMessage]]) -> SweptInbox:
    """The SweptInbox of `held` (robot id -> {neighbour id -> message}), for tests and small callers."""
    owner, nbr = nodes.edges()
    ids = nodes.ids
    msgs, heard = SweptColumns.of(
        [held.get(int(ids[o]), {}).get(int(j)) for o, j in zip(owner.tolist(), nbr.tolist(), strict=True)],
        nodes.beams,
    )
    return SweptInbox(heard, msgs)
