"""The swept node of agent/core/swept/node.py for many robots at once, as numpy columns.

BatchSwept is to SweptNode what BatchNodes (agent/core/paper/batch.py) is to BellmanFordNode: a process
that hosts many robots steps them together, and gets for every robot exactly what its SweptNode would
give from the same reading and inbox (the same floats; tests/test_batch_swept.py drives both round by
round). SweptNode stays the specification.

Layout, as in batch.py: robots by position k in `ids` (ascending); the edges of robot k, one per
neighbour of its reading in the reading's order, are positions off[k]..off[k+1] of the edge arrays
(CSR), `edges()` gives (owner position, neighbour id) per edge. Per (robot, bin) columns are
(n, BINS) arrays, bin h being the robot's own heading bin h (agent/core/swept/moves.py).

- SweptColumns: SweptMessages without their round, one row per robot (what robots say) or per edge
  (what a robot holds from that neighbour). costs NaN = None, hops 0 without a route, scan the
  sender's beams as float32 (n, beams): every robot of a batch has the same number of beams.
- SweptInbox: per edge, whether anything was heard, and the columns heard.
- SweptRound: what a round gives per robot: the columns it says, its class, gamma and theta_d (from
  its reading), and per bin the next state (next_id, next_bin; NONE without a route or at the goal).
  `report(nodes, k, round)` is robot k's SweptReport, `said.message(k, round)` its SweptMessage.

The robots' state that outlives a round is public, for tests and runners that corrupt or inspect it:
seq (n,) and per bin the feasibility distance, has_fd, fd_seq, fd_cost, fd_hops (n, BINS), and the
next hop kept, held and kept (n, BINS; agent/core/swept/batch_damping.py).

A round: each edge's move costs [h][h'] (move_columns.py, all new edges at once) are kept until the
reading or the neighbour's beams change; the offers (edge, h, h') are table plus the neighbour's costs,
and the rule, ties, the seq and requests array operations. An unchanged robot says what it said.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from agent.core.columns import (
    NONE,
    U_CODE,
    Bools,
    Codes,
    Floats,
    Hearers,
    Hosted,
    Ints,
    heard_by,
    hearers,
    segment_min,
    sub_edges,
)
from agent.core.routes import TIE_RELATIVE, Rule
from agent.core.swept.batch_damping import hold_kept, kept_after
from agent.core.swept.batch_view import View, views_of
from agent.core.swept.columns import Scans, SweptColumns, SweptInbox, SweptRound
from agent.core.swept.move_columns import edge_move_costs
from agent.core.swept.place import (
    BINS,
    Box,
    Place,
    neighbour_pose,
    place,
    scan_points,
)
from agent.core.types import Mission

_KEY_SPAN = np.int64(1) << 40  # (hops, id * BINS + bin) as one int64 key: ids are below 2**32
_NO_KEY = np.iinfo(np.int64).max
_NO_SEQ = np.iinfo(np.int64).min
_HEADS = np.arange(BINS, dtype=np.int64)


@dataclass
class _State:
    """The node state that outlives a round: seq per robot, and per bin the feasibility distance and
    the next hop kept (next_hop_every: batch_damping.py)."""

    seq: Ints  # (n,)
    has_fd: Bools  # (n, BINS)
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
        out: Bools = self.seq != other.seq
        for f in _STATE[1:]:
            out |= np.any(getattr(self, f) != getattr(other, f), axis=1)
        return out

    def put(self, rows: Ints, sub: _State) -> None:
        """Rows `rows` become `sub`'s, in order."""
        for f in _STATE:
            getattr(self, f)[rows] = getattr(sub, f)


_STATE = ("seq", "has_fd", "fd_seq", "fd_cost", "fd_hops", "held", "kept")


@dataclass
class _Memo:
    inbox: SweptInbox | None  # of step(); None after step_held(), whose caller says what changed
    before: _State
    after: _State
    out: SweptRound


class BatchSwept(Hosted):
    """The planner state of many robots in the swept model (SweptNode's, as arrays).

    `set_reading` gives a robot its (new) reading; robots join with `add` and leave with `remove`
    (keeping everyone else's state); `step` runs one round for all of them, `step_held` one round
    when every robot holds the same from each sender (a packed process). The arrays a caller passes
    are not kept: it may refill them in place after a step.
    """

    def __init__(self, ids: Iterable[int], mission: Mission, rule: Rule = Rule.FEASIBLE) -> None:
        super().__init__(ids, _STATE)
        self.mission = mission
        self.rule = rule
        n = len(self.ids)
        self.seq: Ints = np.zeros(n, np.int64)
        # the feasibility distance per bin (seq, cost, hops); has_fd False until the bin's first route
        self.has_fd: Bools = np.zeros((n, BINS), bool)
        self.fd_seq: Ints = np.zeros((n, BINS), np.int64)
        self.fd_cost: Floats = np.zeros((n, BINS))
        self.fd_hops: Ints = np.zeros((n, BINS), np.int64)
        # next_hop_every > 1, per bin: the next hop kept (id * BINS + bin + 1; 0: none) and for how many
        # rounds: SweptNode's _next and _kept
        self.held: Ints = np.zeros((n, BINS), np.int64)
        self.kept: Ints = np.zeros((n, BINS), np.int64)
        self._views: dict[int, View] = {}
        self._memo: _Memo | None = None  # the previous round's inputs and outcome (step)
        self._hearers: Hearers | None = None  # who hears each sender (step_held)
        self._beams = 0  # of every reading's scan, as of the last build
        # per robot, from its reading
        self.is_goal: Bools = np.zeros(0, bool)
        self.cls: Codes = np.zeros(0, np.int8)
        self.gamma: Floats = np.zeros(0)
        self.theta_d: Floats = np.zeros(0)
        self.fitting: Bools = np.zeros((0, BINS), bool)
        self.scan: Scans = np.zeros((0, 0), np.float32)  # wire_scan of each robot's own beams
        # per edge: the move costs [h][h'] (NaN: no move) for the beams in _table_scan, if _has_table
        self._table: Floats = np.zeros((0, BINS, BINS))
        self._table_scan: Scans = np.zeros((0, 0), np.float32)
        self._has_table: Bools = np.zeros(0, bool)
        self._built_views: dict[int, tuple[View, int, int]] = {}  # per robot: its view and edges then
        self._places: dict[tuple[bytes, float, Box], Place] = {}  # by beams; hosted senders' own first

    def remove(self, rid: int) -> None:
        super().remove(rid)
        self._views.pop(rid, None)

    @property
    def beams(self) -> int:
        """The number of beams of every hosted robot's scan (0 without scans or readings)."""
        if self._built:
            return self._beams
        return _width(len(r.scan) for r in self._readings.values())

    def _forget(self) -> None:
        self._built = False
        self._memo = None

    def _build(self) -> None:
        """Per-robot and per-edge arrays from the readings (whenever one changed); the move tables of
        robots whose reading is the same object stay."""
        self._check_readings()
        ids = self.ids.tolist()
        stale = []
        for rid in ids:
            view = self._views.get(rid)
            if view is None or view.reading is not self._readings[rid] or view.obj != self.mission.obj:
                stale.append(rid)
        for rid, view in zip(stale, views_of([self._readings[i] for i in stale], self.mission), strict=True):
            self._views[rid] = view
        views = [self._views[rid] for rid in ids]
        self._beams = beams = _width(len(v.scan) for v in views)
        n = len(views)
        degree = np.array([len(v.reading.neighbors) for v in views], np.int64)
        off = np.zeros(n + 1, np.int64)
        np.cumsum(degree, out=off[1:])
        e = int(off[-1])
        table, table_scan = np.full((e, BINS, BINS), np.nan), np.zeros((e, beams), np.float32)
        has_table = np.zeros(e, bool)
        built: dict[int, tuple[View, int, int]] = {}
        for k, (rid, view) in enumerate(zip(ids, views, strict=True)):
            lo, hi = int(off[k]), int(off[k + 1])
            before = self._built_views.get(rid)
            if before is not None and before[0] is view and self._table_scan.shape[1] == beams:
                _, was_lo, was_hi = before
                table[lo:hi] = self._table[was_lo:was_hi]
                table_scan[lo:hi] = self._table_scan[was_lo:was_hi]
                has_table[lo:hi] = self._has_table[was_lo:was_hi]
            built[rid] = (view, lo, hi)
        self._table, self._table_scan = table, table_scan
        self._has_table, self._built_views = has_table, built
        self.off = off
        self.owner = np.repeat(np.arange(n, dtype=np.int64), degree)
        self.nbr = np.array([nb.id for v in views for nb in v.reading.neighbors], np.int64)
        self.is_goal = self.ids == self.mission.goal
        self.cls = np.array([v.cls for v in views], np.int8)
        self.gamma = np.array([v.gamma for v in views], np.float64)
        self.theta_d = np.array([v.theta_d for v in views], np.float64)
        self.fitting = np.zeros((n, BINS), bool)
        self.scan = np.array([v.scan for v in views], np.float32).reshape(n, beams)
        self._places = {}
        for k, v in enumerate(views):
            self.fitting[k, list(v.place.fitting)] = True
            self._places[(self.scan[k].tobytes(), v.reading.scan_range, v.box)] = v.place
        self._built = True
        self._memo = None
        self._hearers = None

    # --- the moves --------------------------------------------------------------------------------------

    def _tables(self, edges: Ints, scans: Scans) -> None:
        """SweptNode's move costs [e][h][h'] (NaN: no move) of these edges into _table, where stale."""
        stale = ~self._has_table[edges]
        if self.beams:
            stale |= np.any(self._table_scan[edges] != scans, axis=1)
        at = np.flatnonzero(stale)
        if len(at):
            redo = edges[at]
            self._table[redo], self._table_scan[redo] = self._moves(redo, scans[at]), scans[at]
            self._has_table[redo] = True

    def warm_local(self) -> None:
        """The move tables of the edges between hosted robots that a round would price, from the
        readings alone: a hosted sender's message carries its own scan (self.scan), so these are the
        tables its first message would have _tables compute (a packed process, before it is ready)."""
        if not self._built:
            self._build()
        if not len(self.nbr):
            return
        pos = np.clip(np.searchsorted(self.ids, self.nbr), 0, len(self.ids) - 1)
        chooses = (self.cls != U_CODE) & ~self.is_goal
        edges = np.flatnonzero((self.ids[pos] == self.nbr) & chooses[self.owner])
        self._tables(edges, self.scan[pos[edges]])

    def _moves(self, at: Ints, scans: Scans) -> Floats:
        """move_costs along these edges for the senders' beams (rows), as columns (NaN: no move)."""
        rows, k = [], self.owner[at]
        for i, (rid, j) in enumerate(zip(self.ids[k].tolist(), (at - self.off[k]).tolist(), strict=True)):
            u = self._views[rid]
            key = (scans[i].tobytes(), u.reading.scan_range, u.box)
            known = self._places.get(key)
            if known is None:
                if len(self._places) > 4 * len(self.ids):  # beams nobody reads any more
                    self._places.clear()
                pts = scan_points(tuple(scans[i].tolist()), u.reading.scan_range)
                known = self._places[key] = place(pts, u.box)
            rows.append((u.place, known, u.box, neighbour_pose(u.reading.neighbors[j])))
        dx, dy, phi = np.array([r[3] for r in rows], float).reshape(-1, 3).T
        us, vs, boxes = [r[0] for r in rows], [r[1] for r in rows], [r[2] for r in rows]
        return edge_move_costs(us, vs, dx, dy, phi, boxes, self.mission.cost)

    # --- one round --------------------------------------------------------------------------------------

    def step(self, inbox: SweptInbox) -> SweptRound:
        """One round for every robot from its inbox (per edge, in the order of edges()).

        Like SweptNode.step's memo: a robot whose inbox and state are those of the previous round says
        what it said then, so only the others are computed."""
        if not self._built:
            self._build()
        memo = self._memo
        moved = None
        if memo is not None and memo.inbox is not None:
            moved = np.zeros(len(self.ids), bool)
            moved[self.owner[inbox.differs(memo.inbox)]] = True

        def gather(edges: Ints | None) -> SweptInbox:
            return inbox if edges is None else inbox.take(edges)

        return self._round(moved, gather, inbox.copy())

    def step_held(self, held: SweptInbox, changed: Ints | None) -> SweptRound:
        """One round when every robot holds the same from each sender (a packed process): `held` is
        indexed by sender id, not by edge, and `changed` names the senders whose row may differ from
        what `held` said at the previous step_held (None: any). Only the robots that hear one of those
        (or whose state moved) are computed, and only their edges are gathered."""
        if not self._built:
            self._build()
        memo = self._memo
        moved = None
        if memo is not None and memo.inbox is None and changed is not None:
            if self._hearers is None:
                self._hearers = hearers(self.owner, self.nbr)
            moved = np.zeros(len(self.ids), bool)
            moved[heard_by(self._hearers, changed)] = True

        def gather(edges: Ints | None) -> SweptInbox:
            nbr = self.nbr if edges is None else self.nbr[edges]
            return held.take(nbr)

        return self._round(moved, gather, None)

    def _state(self) -> _State:
        return _State(*(getattr(self, f) for f in _STATE))

    def _round(
        self, moved: Bools | None, gather: Callable[[Ints | None], SweptInbox], keep: SweptInbox | None
    ) -> SweptRound:
        """The round for every robot: all computed (moved None), or only the robots whose inbox moved
        or whose state did since the previous round, the others saying what they said then."""
        # The state arrays themselves, not copies: they are replaced by fresh ones below and written by
        # nobody after that (_compute takes copies of its rows), so the memo may keep them as they are.
        before = self._state()
        memo = self._memo
        if memo is None or moved is None:
            n = len(self.ids)
            edges = np.arange(len(self.nbr), dtype=np.int64)
            out, after = self._compute(
                np.arange(n, dtype=np.int64), self.off, self.owner, edges, gather(None)
            )
            kept = out.copy()
            self.touched = None
        else:
            robots = np.flatnonzero(moved | before.differs(memo.before))
            self.touched = robots
            kept, after = memo.out, memo.after  # the memo's own copies, brought up to this round in place
            if len(robots):
                off, owner, edges = sub_edges(self.off, robots)
                sub, state = self._compute(robots, off, owner, edges, gather(edges))
                kept.put(robots, sub)
                after.put(robots, state)
            out = kept.copy()
        # Copies: callers may keep or change what they got.
        self._memo = _Memo(keep, before, after, kept)
        for f in _STATE:
            setattr(self, f, getattr(after, f).copy())
        return out

    def _compute(
        self, rows: Ints, off: Ints, owner: Ints, edges: Ints, inbox: SweptInbox
    ) -> tuple[SweptRound, _State]:
        """SweptNode.step for the robots at positions `rows`, whose edges (CSR off/owner, renumbered
        from 0) are `edges` of all, `inbox` holding what they heard on them."""
        n = len(rows)
        st = self._state().take(rows)
        m, heard = inbox.msgs, inbox.heard
        cls = self.cls[rows]
        goal = self.is_goal[rows] & (cls != U_CODE)
        chooses = (cls != U_CODE) & ~self.is_goal[rows]
        asking = heard & m.request
        seq = st.seq.copy()

        # offers: an edge with some cost, heard by a robot that chooses; (edge, h, h') its move + cost
        warm = np.flatnonzero(heard & chooses[owner])  # priced or not yet: one pass, not one a round
        self._tables(edges[warm], m.scan[warm])
        priced = np.flatnonzero(heard & ~np.all(np.isnan(m.costs), axis=1) & chooses[owner])
        c = m.costs[priced][:, None, :]
        offer = self._table[edges[priced]] + c
        valid = ~np.isnan(offer)
        at = owner[priced]  # the robot of each priced edge, ascending
        o_seq = m.seq[priced][:, None, None]
        o_hops = m.hops[priced][:, None, :]
        starts = np.searchsorted(at, np.arange(n, dtype=np.int64))
        empty = np.bincount(at, minlength=n) == 0

        def fd_of(state: _State) -> tuple[Bools, Ints, Bools]:
            """Per offer, against the robot's FD of the offer's bin: has one, its seq, below it."""
            fc, fh = state.fd_cost[at][:, :, None], state.fd_hops[at][:, :, None]
            below: Bools = (c < fc) | ((c == fc) & (o_hops < fh))
            return state.has_fd[at][:, :, None], state.fd_seq[at][:, :, None], below

        feasible_rule = self.rule is Rule.FEASIBLE
        if feasible_rule:
            has, fs, below = fd_of(st)
            mine = valid & (~has | (o_seq > fs) | ((o_seq == fs) & below))
            refused = valid & has & (o_seq == fs) & ~below
        else:
            mine = valid
        lowest = segment_min(np.where(mine, offer, np.inf).min(axis=2), starts, empty, np.inf)
        bound = lowest + np.abs(lowest) * TIE_RELATIVE
        within = mine & (offer <= bound[at][:, :, None])
        key = np.where(
            within,
            (o_hops + 1) * _KEY_SPAN + (self.nbr[edges[priced]] * BINS)[:, None, None] + _HEADS,
            _NO_KEY,
        )
        best = segment_min(key.min(axis=2), starts, empty, _NO_KEY)
        e_i, h_i, h2_i = np.nonzero(within & (key == best[at][:, :, None]))
        r_at = at[e_i]
        route = np.zeros((n, BINS), bool)
        r_cost, r_hops = np.zeros((n, BINS)), np.zeros((n, BINS), np.int64)
        r_seq, r_id, r_bin = (np.zeros((n, BINS), np.int64) for _ in range(3))
        route[r_at, h_i] = True
        r_cost[r_at, h_i] = offer[e_i, h_i, h2_i]
        r_hops[r_at, h_i] = o_hops[e_i, 0, h2_i] + 1
        r_seq[r_at, h_i] = o_seq[e_i, 0, 0]
        r_id[r_at, h_i] = self.nbr[edges[priced[e_i]]]
        r_bin[r_at, h_i] = h2_i
        every = self.mission.next_hop_every
        if every > 1:
            via_id = self.nbr[edges[priced]]
            hold_kept(st.held, st.kept, every, route, (r_cost, r_hops, r_seq, r_id, r_bin), mine, offer,
                      o_hops, o_seq, at, via_id)  # fmt: skip
        routed = route.any(axis=1)
        request: Bools = np.zeros(n, bool)

        if not feasible_rule:
            seq = np.where(routed, np.where(route, r_seq, _NO_SEQ).max(axis=1), seq)
        else:
            # one seq per robot: the newest route's, else the newest FD's; only routes under it are said
            any_fd = st.has_fd.any(axis=1)
            stale = np.where(st.has_fd, st.fd_seq, _NO_SEQ).max(axis=1)
            newest = np.where(route, r_seq, _NO_SEQ).max(axis=1)
            seq = np.where(chooses, np.where(routed, newest, np.where(any_fd, stale, seq)), seq)
            old_has_fd, chosen = st.has_fd, route
            route = route & (r_seq == seq[:, None])
            moves_fd = route & (
                ~st.has_fd
                | (r_seq > st.fd_seq)
                | (r_cost < st.fd_cost)
                | ((r_cost == st.fd_cost) & (r_hops < st.fd_hops))
            )
            st.fd_seq = np.where(moves_fd, r_seq, st.fd_seq)
            st.fd_cost = np.where(moves_fd, r_cost, st.fd_cost)
            st.fd_hops = np.where(moves_fd, r_hops, st.fd_hops)
            st.has_fd = st.has_fd | moves_fd
            # a refused route that beats ours stays refused until the seq moves on (RFC 8966, 3.8.2.2)
            has, fs, below = fd_of(st)
            threshold = (r_cost * (1 - TIE_RELATIVE))[at][:, :, None]
            beats = refused & (offer < threshold) & (o_seq == fs) & ~below
            asks = route & _per_bin(beats, at, n)
            ahead = np.full(n, -1, np.int64)  # per robot: the newest seq a neighbour says a route under
            np.maximum.at(ahead, at, m.seq[priced])
            stuck = _per_bin(refused, at, n) | (_per_bin(valid, at, n) & (st.fd_seq > ahead[:, None]))
            asks |= ~chosen & old_has_fd & (st.fd_seq >= seq[:, None]) & stuck
            request = np.any(asks, axis=1)
            # requests from farther out pass on toward the goal
            fewest = np.where(route, r_hops, _NO_KEY).min(axis=1)
            theirs = np.where(np.isnan(m.costs), _NO_KEY, m.hops).min(axis=1)  # no cost: farther than any
            onward = asking & (m.seq >= seq[owner]) & (theirs > fewest[owner])
            request |= route.any(axis=1) & (np.bincount(owner[onward], minlength=n) > 0)

        # the goal: answers the newest request with a newer seq, holds cost 0 where the object fits
        for g in np.flatnonzero(goal).tolist():
            lo, hi = int(off[g]), int(off[g + 1])
            ask = asking[lo:hi] & (m.seq[lo:hi] >= seq[g])
            if np.any(ask):
                seq[g] = int(m.seq[lo:hi][ask].max()) + 1
        fits = goal[:, None] & self.fitting[rows]
        route |= fits
        r_cost[fits], r_hops[fits] = 0.0, 0
        st.seq = seq

        said = SweptColumns(
            np.where(route, r_cost, np.nan),
            np.where(route, r_hops, 0),
            seq.copy(),
            request,
            self.scan[rows],
        )
        nexts = route & ~fits
        if every > 1:
            st.held, st.kept = kept_after(st.held, st.kept, every, nexts, r_id, r_bin)
        return (
            SweptRound(
                said,
                cls.copy(),
                self.gamma[rows],
                self.theta_d[rows],
                np.where(nexts, r_id, NONE),
                np.where(nexts, r_bin, NONE),
            ),
            st,
        )


def _width(lengths: Iterable[int]) -> int:
    widths = set(lengths)
    if len(widths) > 1:
        raise ValueError(f"readings with scans of different lengths: {sorted(widths)}")
    return widths.pop() if widths else 0


def _per_bin(offers: Bools, at: Ints, n: int) -> Bools:
    """Per (robot, bin): does any of its offers (edge at[e], bin, neighbour's bin) hold?"""
    out = np.zeros((n, BINS), bool)
    e_i, h_i = np.nonzero(offers.any(axis=2))
    out[at[e_i], h_i] = True
    return out
