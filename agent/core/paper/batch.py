"""The Bellman-Ford node of agent/core/paper/node.py for many robots at once, as numpy arrays.

A process that hosts K robots steps them together: their classification, theta_d and gamma, the
Table 1 cost of every (robot, neighbour) edge, the feasibility condition, sequence numbers, requests
and tie-breaks are columns, and one round is a few dozen array operations instead of K Python steps.

BellmanFordNode stays the specification. This module computes, for every robot, exactly what that
node would compute from the same reading and the same inbox: the same floats from the same operations
in the same order (tests/test_batch_core.py drives both on random worlds, losses, membership changes
and corrupted state, and requires identical reports and messages, round by round). Each robot's round
still uses only its own reading and its neighbours' messages: the arrays only hold many robots' rounds
side by side.

Layout: robots by position k in `ids` (ascending); the edges of robot k, one per neighbour of its
reading in the reading's order, are positions off[k]..off[k+1] of the edge arrays (CSR). An inbox is
given per edge (`Inbox`): the message robot k holds from that neighbour, or none.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from agent.core.classify import classify, gamma, theta_d
from agent.core.columns import (
    CLASS_CODE,
    NONE,
    S_CODE,
    SM_CODE,
    U_CODE,
    Bools,
    Codes,
    Floats,
    Hearers,
    Hosted,
    Inbox,
    Ints,
    heard_by,
    hearers,
    segment_min,
    sub_edges,
)
from agent.core.paper.batch_witness import EdgeWitness, witnessed
from agent.core.paper.columns import Messages, Round
from agent.core.paper.cost import ANGLE_NOISE
from agent.core.routes import TIE_RELATIVE, Rule
from agent.core.types import CostParams, Metric, Mission, SafetyClass, StateMessage

_ID_SPAN = np.int64(1) << 32  # (hops, id) as one int64 key: ids are below 2**32
_HALF_PI = math.pi / 2.0


class BatchNodes(Hosted):
    """The planner state of K robots (BellmanFordNode's, as arrays). Knows their ids and the mission.

    `set_reading` gives a robot its (new) reading; robots join with `add` and leave with `remove`
    (keeping everyone else's state); `step` runs one round for all of them.
    """

    def __init__(
        self,
        ids: Iterable[int],
        mission: Mission,
        rule: Rule = Rule.FEASIBLE,
        edge: EdgeColumns | None = None,
    ) -> None:
        super().__init__(ids, _STATE)
        self.mission = mission
        self.rule = rule
        self.edge: EdgeColumns = edge or table1_columns  # the node's edge cost as columns
        k = len(self.ids)
        self.seq: Ints = np.zeros(k, np.int64)
        # the feasibility distance (seq, cost, hops); has_fd False until the first route
        self.has_fd: Bools = np.zeros(k, bool)
        self.fd_seq: Ints = np.zeros(k, np.int64)
        self.fd_cost: Floats = np.zeros(k)
        self.fd_hops: Ints = np.zeros(k, np.int64)
        # next_hop_every > 1: the next hop kept (its id + 1; 0: none) and for how many rounds (at most
        # next_hop_every): BellmanFordNode's _next and _kept
        self.held: Ints = np.zeros(k, np.int64)
        self.kept: Ints = np.zeros(k, np.int64)
        self._memo: _Memo | None = None  # the previous round's inputs and outcome (step)
        self._hearers: Hearers | None = None  # who hears each sender (step_held)
        self.is_goal: Bools = np.zeros(0, bool)
        # per robot, from its reading
        self.cls: Codes = np.zeros(0, np.int8)
        self.gamma: Floats = np.zeros(0)
        self.theta: Floats = np.zeros(0)
        # per edge
        self.range: Floats = np.zeros(0)
        self.rel_heading: Floats = np.zeros(0)

    def _forget(self) -> None:
        self._built = False
        self._memo = None

    def _build(self) -> None:
        """Per-robot and per-edge arrays from the readings (whenever one changed)."""
        self._check_readings()
        obj = self.mission.obj
        readings = [self._readings[rid] for rid in self.ids.tolist()]
        classes = [classify(r.obstacle_range, obj) for r in readings]
        self.cls = np.array([CLASS_CODE[c] for c in classes], np.int8)
        self.gamma = np.array([gamma(r.obstacle_range, obj) for r in readings], np.float64)
        self.theta = np.array(
            [
                theta_d(r.obstacle_bearing) if c is SafetyClass.SM else math.nan
                for r, c in zip(readings, classes)
            ],
            np.float64,
        )
        degree = np.array([len(r.neighbors) for r in readings], np.int64)
        self.off = np.zeros(len(readings) + 1, np.int64)
        np.cumsum(degree, out=self.off[1:])
        self.owner = np.repeat(np.arange(len(readings), dtype=np.int64), degree)
        self.nbr = np.array([nb.id for r in readings for nb in r.neighbors], np.int64)
        self.range = np.array([nb.range for r in readings for nb in r.neighbors], np.float64)
        self.rel_heading = np.array([nb.rel_heading for r in readings for nb in r.neighbors], np.float64)
        # bounds above MaxDim/2 refute nothing: points farther than that are skipped
        self.witness = EdgeWitness(witnessed(readings, obj.max_dim / 2.0))
        self.is_goal = self.ids == self.mission.goal
        self._built = True
        self._memo = None
        self._hearers = None

    # --- one round --------------------------------------------------------------------------------------

    def step(self, inbox: Inbox[Messages]) -> Round:
        """One round for every robot from its inbox (per edge, in the order of edges()).

        Like BellmanFordNode.step's memo: a robot whose inbox and state are those of the previous
        round says what it said then, so only the others are computed (once the wave has passed a
        robot, and before it reaches it, that is most robots of most rounds)."""
        if not self._built:
            self._build()
        memo = self._memo
        moved = None
        if memo is not None and memo.inbox is not None:
            moved = np.zeros(len(self.ids), bool)
            moved[self.owner[inbox.differs(memo.inbox)]] = True

        # A copy: callers refill their inbox arrays in place.
        def gather(edges: Ints | None) -> Inbox[Messages]:
            return inbox if edges is None else inbox.take(edges)

        return self._round(moved, gather, inbox.copy())

    def step_held(self, held: Inbox[Messages], changed: Ints | None) -> Round:
        """One round when every robot holds the same from each sender (a packed process): `held` is
        indexed by sender id, not by edge, and `changed` names the senders whose row may differ from
        what `held` said at the previous step_held (None: any). Only the robots that hear one of those
        (or whose state moved) are computed, and only their edges are gathered."""
        if not self._built:
            self._build()
        memo = self._memo
        moved = None
        if memo is not None and memo.inbox is None and changed is not None:
            moved = np.zeros(len(self.ids), bool)
            moved[self._heard_by(changed)] = True

        def gather(edges: Ints | None) -> Inbox[Messages]:
            nbr = self.nbr if edges is None else self.nbr[edges]
            return held.take(nbr)

        return self._round(moved, gather, None)

    def _heard_by(self, senders: Ints) -> Ints:
        """The positions of the robots that hear one of `senders`."""
        if self._hearers is None:
            self._hearers = hearers(self.owner, self.nbr)
        return heard_by(self._hearers, senders)

    def _round(
        self,
        moved: Bools | None,
        gather: Callable[[Ints | None], Inbox[Messages]],
        keep: Inbox[Messages] | None,
    ) -> Round:
        """The round for every robot: all computed (moved None), or only the robots whose inbox moved
        or whose state did since the previous round, the others saying what they said then."""
        # The state arrays themselves, not copies: they are replaced by fresh ones below and written by
        # nobody after that (a round's frame computes on copies), so the memo may keep them as they are.
        before = _State(*(getattr(self, f) for f in _STATE))
        memo = self._memo
        if memo is None or moved is None:
            frame = self._frame(None)
            out = frame.round(gather(None), self.mission, self.rule, self.edge)
            after, kept = frame.state, out.copy()
            self.touched = None
        else:
            robots = np.flatnonzero(moved | before.differs(memo.before))
            kept, after = memo.out, memo.after  # the memo's own copies, brought up to this round in place
            if len(robots):
                frame = self._frame(robots)
                sub = frame.round(gather(frame.edges), self.mission, self.rule, self.edge)
                kept.put(robots, sub)
                after.put(robots, frame.state)
            out = kept.copy()
            self.touched = robots
        # Copies: callers may keep or change what they got.
        self._memo = _Memo(keep, before, after, kept)
        for f in _STATE:
            setattr(self, f, getattr(after, f).copy())
        return out

    def _frame(self, robots: Ints | None) -> Frame:
        """The arrays of the robots at positions `robots` (None: all), their edges renumbered."""
        state = _State(*(getattr(self, f) for f in _STATE))
        if robots is None:
            edges: Ints = np.arange(len(self.nbr), dtype=np.int64)
            return Frame(self.cls, self.theta, self.gamma, self.is_goal, state.copy(), self.off, self.owner,
                          self.nbr, self.range, self.rel_heading, edges, self.witness)  # fmt: skip
        off, owner, edges = sub_edges(self.off, robots)
        return Frame(
            self.cls[robots], self.theta[robots], self.gamma[robots], self.is_goal[robots],
            state.take(robots), off, owner, self.nbr[edges], self.range[edges], self.rel_heading[edges],
            edges, self.witness,
        )  # fmt: skip


_STATE = ("seq", "has_fd", "fd_seq", "fd_cost", "fd_hops", "held", "kept")  # _State's fields


@dataclass
class _State:
    """The node state that outlives a round, per robot: seq, the feasibility distance, and the next
    hop kept (next_hop_every)."""

    seq: Ints
    has_fd: Bools
    fd_seq: Ints
    fd_cost: Floats
    fd_hops: Ints
    held: Ints
    kept: Ints

    def copy(self) -> _State:
        return _State(*(getattr(self, f).copy() for f in _STATE))

    def take(self, rows: Ints) -> _State:
        return _State(*(getattr(self, f)[rows] for f in _STATE))

    def differs(self, other: _State) -> Bools:
        out: Bools = np.zeros(len(self.seq), bool)
        for f in _STATE:
            out |= getattr(self, f) != getattr(other, f)
        return out

    def put(self, rows: Ints, sub: _State) -> None:
        """Rows `rows` become `sub`'s, in order."""
        for f in _STATE:
            getattr(self, f)[rows] = getattr(sub, f)


@dataclass
class _Memo:
    inbox: Inbox[Messages] | None  # of step(); None after step_held(), whose caller says what changed
    before: _State
    after: _State
    out: Round


@dataclass
class Frame:
    """Some robots (all, or those with new inputs) with their edges renumbered 0.. (CSR): what one
    round computes from. `state` is theirs, updated by round()."""

    cls: Codes
    theta: Floats
    gamma: Floats
    is_goal: Bools
    state: _State
    off: Ints
    owner: Ints
    nbr: Ints
    range: Floats
    rel_heading: Floats
    edges: Ints  # the positions of these edges among all of BatchNodes' edges
    witness: EdgeWitness  # what the owners' readings bound of the neighbours, along all edges

    def round(self, inbox: Inbox[Messages], mission: Mission, rule: Rule, edge: EdgeColumns) -> Round:
        k = len(self.cls)
        st = self.state
        m, heard = inbox.msgs, inbox.heard
        owner, starts = self.owner, self.off[:-1]
        empty = self.off[1:] == starts
        u_cls = self.cls
        feasible_rule = rule is Rule.FEASIBLE

        w, exists = edge(self, m, mission.cost)
        # a class or theta_d the owner's readings refute has no edge (witness.py refutes, refutes_theta)
        offered = heard & ~np.isnan(m.cost)
        refuted, theta_refuted = self.witness.refuted(self.edges, m, offered, self.rel_heading, mission.obj)
        valid = (
            offered & exists & ~refuted & ~theta_refuted
        )  # an offer: w + its cost, hops + 1, via nbr, its seq
        offer = w + m.cost
        o_hops = m.hops + 1
        asking = heard & m.request

        if feasible_rule:  # by FD before this round
            e_seq, e_cost, e_hops = st.fd_seq[owner], st.fd_cost[owner], st.fd_hops[owner]
            below_fd = (m.cost < e_cost) | ((m.cost == e_cost) & (m.hops < e_hops))
            feasible = valid & (~st.has_fd[owner] | (m.seq > e_seq) | ((m.seq == e_seq) & below_fd))
        else:
            feasible = valid

        route_cost, route_hops, route_next, route_seq, has_route = self.pick(
            feasible, offer, o_hops, m.seq, starts, empty
        )
        chooses = (u_cls != U_CODE) & ~self.is_goal
        has_route &= chooses
        every = mission.next_hop_every
        if every > 1:  # keep the next hop for `every` rounds while it still offers a feasible route
            cur = st.held - 1
            e = np.flatnonzero(feasible & (self.nbr == cur[owner]))
            via = np.full(k, -1, np.int64)
            via[owner[e]] = e  # neighbour ids are unique: at most one edge per robot
            hold = has_route & (cur >= 0) & (route_next != cur) & (st.kept < every) & (via >= 0)
            at = via[hold]
            route_cost[hold], route_hops[hold], route_next[hold] = offer[at], o_hops[at], self.nbr[at]
            route_seq[hold] = m.seq[at]
        seq = st.seq.copy()
        request = np.zeros(k, bool)

        # the goal: answers the newest request with a newer seq
        goal = self.is_goal & (u_cls != U_CODE)
        if np.any(goal):
            for g in np.flatnonzero(goal).tolist():
                lo, hi = self.off[g], self.off[g + 1]
                ask = asking[lo:hi] & (m.seq[lo:hi] >= seq[g])
                if np.any(ask):
                    seq[g] = int(m.seq[lo:hi][ask].max()) + 1
            has_route |= goal
            route_cost[goal], route_hops[goal], route_next[goal] = 0.0, 0, NONE
            route_seq[goal] = seq[goal]

        if feasible_rule:
            request = self.feasibility(
                chooses, has_route, route_cost, route_hops, route_seq, seq, valid, offer, m, asking,
                starts, empty,
            )  # fmt: skip
        st.seq = seq

        cost = np.where(has_route, route_cost, np.nan)
        hops = np.where(has_route, route_hops, NONE)
        next_hop = np.where(has_route, route_next, NONE)
        if every > 1:
            new = next_hop + 1
            st.kept = np.where(new == st.held, np.minimum(st.kept + 1, every), 1)
            st.held = new
        said = Messages(
            u_cls.copy(), cost, self.theta.copy(), np.where(has_route, route_hops, 0), seq.copy(), request
        )
        witnessed = np.bincount(owner[offered & exists & refuted], minlength=k) * chooses
        theta_witnessed = np.bincount(owner[offered & exists & theta_refuted], minlength=k) * chooses
        return Round(said, self.gamma.copy(), next_hop, hops, witnessed.astype(np.int64),
                     theta_witnessed.astype(np.int64))  # fmt: skip

    def pick(
        self, eligible: Bools, offer: Floats, o_hops: Ints, o_seq: Ints, starts: Ints, empty: Bools
    ) -> tuple[Floats, Ints, Ints, Ints, Bools]:
        """node._pick per robot: the cheapest eligible offer, ties (within TIE_RELATIVE) to the fewest
        hops, then the lowest neighbour id. Returns (cost, hops, next hop, seq, has one)."""
        k = len(self.cls)
        lowest = segment_min(np.where(eligible, offer, np.inf), starts, empty, np.inf)
        bound = lowest + np.abs(lowest) * TIE_RELATIVE
        within = eligible & (offer <= bound[self.owner])
        key = np.where(within, o_hops * _ID_SPAN + self.nbr, np.iinfo(np.int64).max)
        best = segment_min(key, starts, empty, np.iinfo(np.int64).max)
        chosen = np.flatnonzero(within & (key == best[self.owner]))
        at = self.owner[chosen]
        cost, hops, nxt, seq = np.zeros(k), np.zeros(k, np.int64), np.full(k, NONE), np.zeros(k, np.int64)
        cost[at], hops[at], nxt[at], seq[at] = offer[chosen], o_hops[chosen], self.nbr[chosen], o_seq[chosen]
        has = np.zeros(k, bool)
        has[at] = True
        return cost, hops, nxt, seq, has

    def feasibility(
        self,
        chooses: Bools,
        has_route: Bools,
        route_cost: Floats,
        route_hops: Ints,
        route_seq: Ints,
        seq: Ints,
        valid: Bools,
        offer: Floats,
        m: Messages,
        asking: Bools,
        starts: Ints,
        empty: Bools,
    ) -> Bools:
        """node._update_feasibility and the refused-route request of node._choose, for the robots that
        choose a route (not U, not the goal). Updates seq and FD in place; returns the requests."""
        k = len(self.cls)
        st, owner = self.state, self.owner
        routed = chooses & has_route
        retracted = chooses & ~has_route
        # a route: take its seq, move FD if it is newer or smaller
        moved = routed & (
            ~st.has_fd
            | (route_seq > st.fd_seq)
            | (route_cost < st.fd_cost)
            | ((route_cost == st.fd_cost) & (route_hops < st.fd_hops))
        )
        seq[routed] = route_seq[routed]
        st.fd_seq = np.where(moved, route_seq, st.fd_seq)
        st.fd_cost = np.where(moved, route_cost, st.fd_cost)
        st.fd_hops = np.where(moved, route_hops, st.fd_hops)
        st.has_fd = st.has_fd | moved
        # pass requests on from farther out, unless this route answers them
        e_routed = routed[owner]
        onward = asking & e_routed & (m.seq >= seq[owner]) & (np.isnan(m.cost) | (m.hops > route_hops[owner]))
        request = np.bincount(owner[onward], minlength=k) > 0
        # retracted after having routed: ask for a seq newer than the stale routes'
        stale = retracted & st.has_fd
        seq[stale] = st.fd_seq[stale]
        request |= stale
        # a refused offer that beats the route asks for a newer seq too (RFC 8966, 3.8.2.2)
        e_seq, e_cost, e_hops = st.fd_seq[owner], st.fd_cost[owner], st.fd_hops[owner]
        below = (m.cost < e_cost) | ((m.cost == e_cost) & (m.hops < e_hops))
        refused = valid & (routed & ~request)[owner] & (m.seq == e_seq) & ~below
        if np.any(refused):
            r_cost, _, _, _, r_has = self.pick(refused, offer, m.hops + 1, m.seq, starts, empty)
            threshold = route_cost * (1 - TIE_RELATIVE)
            request |= routed & r_has & (r_cost < threshold)
        return request


def table1_columns(f: Frame, m: Messages, p: CostParams) -> tuple[Floats, Bools]:
    """w(u, v) along every edge from the neighbour's class and theta_d, and where it exists.

    agent/core/paper/cost.py edge_cost as columns, with the neighbour's theta turned into u's frame."""
    u_cls = f.cls[f.owner]
    exists = (u_cls != U_CODE) & (m.cls != U_CODE)
    d = np.ones(len(f.range)) if p.metric is Metric.HOPS else f.range
    force, tau, alpha = p.force, p.torque, p.alpha
    w = force * d  # v in S
    minor = alpha * force * d
    to_sm = m.cls == SM_CODE
    from_s = to_sm & (u_cls == S_CODE)
    w = np.where(from_s, minor + tau * _HALF_PI, w)
    both = to_sm & (u_cls == SM_CODE)
    if np.any(both):
        turned = m.theta[both] + f.rel_heading[both]
        gap = np.abs(f.theta[f.owner[both]] - turned) % math.pi
        gap = np.minimum(gap, math.pi - gap)
        gap[gap < ANGLE_NOISE] = 0.0
        w[both] = minor[both] + tau * gap
    return w, exists


# w(u, v) and where it exists along a Frame's edges, given the neighbours' messages: an EdgeCost
# (agent/core/paper/cost.py) as columns, computing for each edge the same float
EdgeColumns = Callable[[Frame, Messages, CostParams], tuple[Floats, Bools]]


def inbox_of(nodes: BatchNodes, held: Mapping[int, Mapping[int, StateMessage]]) -> Inbox[Messages]:
    """The Inbox of `held` (robot id -> {neighbour id -> message}), for tests and small callers."""
    owner, nbr = nodes.edges()
    ids = nodes.ids
    msgs, heard = Messages.of(
        [held.get(int(ids[o]), {}).get(int(j)) for o, j in zip(owner.tolist(), nbr.tolist())]
    )
    return Inbox(heard, msgs)
