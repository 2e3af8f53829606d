"""What the paper's batch core's robots say and hold, as columns: Messages (StateMessage's fields per
robot or per edge) and a round's Round (reports, messages, next hops)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from agent.core.columns import (
    CLASS_CODE,
    CODE_CLASS,
    NONE,
    U_CODE,
    Bools,
    Codes,
    Columns,
    Floats,
    Ints,
    same_floats,
)
from agent.core.types import NodeReport, StateMessage

if TYPE_CHECKING:  # the batch core builds these
    from agent.core.paper.batch import BatchNodes


@dataclass
class Messages(Columns):
    """StateMessages without their round, as columns: what robots say (a batch's rows) or what a
    robot holds from each neighbour (an inbox's rows, with `heard`)."""

    columns = ("cls", "cost", "theta", "hops", "seq", "request")

    cls: Codes  # S_CODE / SM_CODE / U_CODE
    cost: Floats  # NaN: no cost
    theta: Floats  # [rad] in the sender's frame; NaN unless SM
    hops: Ints
    seq: Ints
    request: Bools

    @classmethod
    def empty(cls, n: int) -> Messages:
        return cls(
            np.full(n, U_CODE, np.int8),
            np.full(n, np.nan),
            np.full(n, np.nan),
            np.zeros(n, np.int64),
            np.zeros(n, np.int64),
            np.zeros(n, bool),
        )

    @classmethod
    def of(cls, msgs: Sequence[StateMessage | None]) -> tuple[Messages, Bools]:
        """Columns of these messages (None: a row with nothing heard), and which rows hold one."""
        out = cls.empty(len(msgs))
        heard = np.zeros(len(msgs), bool)
        for k, m in enumerate(msgs):
            if m is None:
                continue
            heard[k] = True
            out.cls[k] = CLASS_CODE[m.cls]
            out.cost[k] = np.nan if m.cost is None else m.cost
            out.theta[k] = np.nan if m.theta_d is None else m.theta_d
            out.hops[k], out.seq[k], out.request[k] = m.hops, m.seq, m.request
        return out, heard

    def differs(self, other: Messages) -> Bools:
        """Per row: is it another message than `other`'s row (NaN, for None, equal to NaN)?"""
        out: Bools = (
            (self.cls != other.cls)
            | ~same_floats(self.cost, other.cost)
            | ~same_floats(self.theta, other.theta)
            | (self.hops != other.hops)
            | (self.seq != other.seq)
            | (self.request != other.request)
        )
        return out

    def message(self, k: int, round_no: int) -> StateMessage:
        cost, theta = float(self.cost[k]), float(self.theta[k])
        return StateMessage(
            round_no,
            CODE_CLASS[self.cls[k]],
            None if math.isnan(cost) else cost,
            None if math.isnan(theta) else theta,
            int(self.hops[k]),
            int(self.seq[k]),
            bool(self.request[k]),
        )


@dataclass
class Round:
    """What a round gives for every robot (by position): its reports' fields and its message."""

    said: Messages  # the StateMessage fields after the round (hops 0 without a route)
    gamma: Floats
    next_hop: Ints  # NONE: no route (or the goal)
    hops: Ints  # NONE: no route
    refuted: Ints  # offers refused because the robot's readings refute their class (witness.py)
    theta_refuted: Ints  # offers refused because they refute their theta_d

    def copy(self) -> Round:
        return Round(
            self.said.copy(), self.gamma.copy(), self.next_hop.copy(), self.hops.copy(), self.refuted.copy(),
            self.theta_refuted.copy(),
        )  # fmt: skip

    def put(self, rows: Ints, sub: Round) -> None:
        """The robots at positions `rows` become `sub`'s, in order."""
        self.said.put(rows, sub.said)
        self.gamma[rows], self.next_hop[rows], self.hops[rows] = sub.gamma, sub.next_hop, sub.hops
        self.refuted[rows], self.theta_refuted[rows] = sub.refuted, sub.theta_refuted

    def report(self, nodes: BatchNodes, k: int, round_no: int) -> NodeReport:
        """Robot k's NodeReport, as BellmanFordNode.step would give it."""
        m = self.said.message(k, round_no)
        hops, nxt = int(self.hops[k]), int(self.next_hop[k])
        return NodeReport(
            int(nodes.ids[k]),
            round_no,
            m.cls,
            float(self.gamma[k]),
            m.theta_d,
            m.cost,
            None if nxt == NONE else nxt,
            None if hops == NONE else hops,
            nodes.neighbors_of(k),
            m.seq,
            m.request,
        )
