"""moves() of agent/core/swept/moves.py (the specification) for many edges at once, as numpy columns.

A swarm's move tables are a few hundred cells per edge and thousands of edges, and the scalar moves()
spends its time in Python per edge and per screw. edge_moves computes every edge's table in one pass
of array operations over (edge, point), (edge, heading, point), (edge, h, h') and, for the screws,
(screw, sample, point): the same tests in the same order on the same floats, so its tables equal
moves()' cell for cell and bit for bit (tests/test_move_columns.py drives both on random edges and
on the shipped worlds' edges). Where the specification calls math (math.hypot, math.cos), so does
this module, per element; where it calls numpy, the same numpy function per element. Only the
orders of the reductions differ (any, max), which are exact.

Two parts stay scalar, called per edge where they occur: a turn in place that the other robot's
points block too (moves._turning, rare: a neighbour's point within the box's reach of the robot),
and a point whose distance to the segment is within rounding of the box's reach (moves._near).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np

from agent.core.columns import Bools, Codes, Floats, Ints
from agent.core.swept.moves import Move, Moves, _into, _segment_distance, _turning
from agent.core.swept.place import BINS, SCREW_STEP, Box, Gaps, Place, Where
from agent.core.types import CostParams, Metric

OPTIONS = ("", "A", "B", "C")  # a MoveColumns.option code -> Move.option (0: no move at all)
_A, _B, _C = 1, 2, 3
_PI = math.pi

# (screw, sample, point) elements per pass of the screw test: bounds the memory of one pass
_CHUNK = 1 << 16


class MoveColumns(NamedTuple):
    """Every edge's moves [e][h][h'] as columns: moves()' Move fields, option 0 where it has None."""

    cost: Floats  # NaN: no move
    option: Codes  # index into OPTIONS
    turn: Floats  # [rad]
    heading: Floats  # [rad] in u's frame

    def table(self, e: int) -> Moves:
        """Edge e's table as moves() gives it."""
        return tuple(self.row(e, h) for h in range(BINS))

    def cell(self, e: int, h: int, h2: int) -> Move | None:
        """Edge e's move from u's bin h to v's bin h2, as moves() gives it."""
        o = int(self.option[e, h, h2])
        if o == 0:
            return None
        return Move(
            float(self.cost[e, h, h2]), OPTIONS[o], float(self.turn[e, h, h2]), float(self.heading[e, h, h2])
        )

    def row(self, e: int, h: int) -> tuple[Move | None, ...]:
        """Edge e's moves from u's bin h, as moves() gives them."""
        new = tuple.__new__
        return tuple(
            None if o == 0 else new(Move, (c, OPTIONS[o], t, hd))
            for c, o, t, hd in zip(
                self.cost[e, h].tolist(),
                self.option[e, h].tolist(),
                self.turn[e, h].tolist(),
                self.heading[e, h].tolist(),
                strict=True,
            )
        )


class _Places:
    """The places of a call as rows of arrays (each distinct object once)."""

    def __init__(self, places: Sequence[Place]) -> None:
        row: dict[int, int] = {}
        self.of: list[Place] = []
        index = []
        for p in places:
            k = row.get(id(p))
            if k is None:
                k = row[id(p)] = len(self.of)
                self.of.append(p)
            index.append(k)
        self.index: Ints = np.array(index, np.int64)
        of = self.of
        self.count: Ints = np.array([len(p.points) for p in of], np.int64)
        self.start: Ints = np.zeros(len(of), np.int64)
        np.cumsum(self.count[:-1], out=self.start[1:])
        flat = np.array([xy for p in of for xy in p.points], float).reshape(-1, 2)
        self.x, self.y = flat[:, 0].copy(), flat[:, 1].copy()
        self.headings: Floats = np.array([p.headings for p in of], float).reshape(-1, BINS)
        self.fitting: Bools = np.zeros((len(of), BINS), bool)
        for k, p in enumerate(of):
            self.fitting[k, list(p.fitting)] = True
        self.free: Bools = np.array([not p.blocked for p in of], bool)  # turns_freely
        self.open: Bools = np.array([p.gaps is None for p in of], bool)
        self.lo, self.hi = _gap_rows([p.gaps for p in of])
        self.gap, self.unrolled = _where_rows([p.bins for p in of])


def _gap_rows(gaps: Sequence[Gaps]) -> tuple[Floats, Floats]:
    """Gaps as (rows, widest) lo and hi, NaN past a row's own (which no comparison holds)."""
    width = max((len(g) for g in gaps if g is not None), default=0)
    lo, hi = np.full((len(gaps), max(width, 1)), np.nan), np.full((len(gaps), max(width, 1)), np.nan)
    for k, g in enumerate(gaps):
        if g:
            lo[k, : len(g)], hi[k, : len(g)] = zip(*g, strict=True)
    return lo, hi


def _where_rows(bins: Sequence[Sequence[Where]]) -> tuple[Ints, Floats]:
    """Located bins as (rows, BINS): the gap (-1 blocked) and the unrolled heading (0.0 blocked)."""
    gap = np.array([[-1 if w is None else w[0] for w in row] for row in bins], np.int64).reshape(-1, BINS)
    unrolled = np.array([[0.0 if w is None else w[1] for w in row] for row in bins], float)
    return gap, unrolled.reshape(-1, BINS)


def _segments(count: Ints) -> tuple[Ints, Ints]:
    """For rows of count[e] elements each: every element's row and its place within the row."""
    row = np.repeat(np.arange(len(count), dtype=np.int64), count)
    starts = np.zeros(len(count), np.int64)
    np.cumsum(count[:-1], out=starts[1:])
    return row, np.arange(int(count.sum()), dtype=np.int64) - starts[row]


def _any_by(row: Ints, values: Bools, rows: int) -> Bools:
    """Per row: does any element of it (values[i] of element i, any trailing shape) hold?"""
    out = np.zeros((rows, *values.shape[1:]), bool)
    hit = np.nonzero(values)
    out[(row[hit[0]], *hit[1:])] = True
    return out


def _mod_pi(a: Floats) -> Floats:
    """geometry.mod_pi element by element (numpy's remainder is Python's float %)."""
    r = np.remainder(a, _PI)
    out: Floats = np.where(r >= _PI, 0.0, r)
    return out


def _locate(lo: Floats, hi: Floats, open_: Bools, theta: Floats) -> tuple[Ints, Floats]:
    """place.locate for headings theta (E, K) among each edge's gaps (lo, hi: (E, G)); open_: no gap
    is blocked. The gap (-1 where the heading is blocked) and the heading unrolled into it (0.0)."""
    t = _mod_pi(theta)
    tp = t + _PI
    lo3, hi3 = lo[:, None, :], hi[:, None, :]
    in1 = (lo3 < t[..., None]) & (t[..., None] < hi3)
    inside = in1 | ((lo3 < tp[..., None]) & (tp[..., None] < hi3))
    found = inside.any(axis=2)
    k = np.argmax(inside, axis=2)
    first_t = np.take_along_axis(in1, k[..., None], axis=2)[..., 0]
    gap = np.where(open_[:, None], 0, np.where(found, k, -1))
    unrolled = np.where(open_[:, None], t, np.where(found, np.where(first_t, t, tp), 0.0))
    return gap.astype(np.int64), unrolled


def _turns(open_: Bools, turn: Floats) -> Floats:
    """moves._turns per edge: the unrolled difference inside a gap, the shorter way where all is open.
    There both headings lie in [0, pi), so turn in (-pi, pi), whose mod_pi (Python's % pi) is turn,
    or turn + pi below 0, and 0.0 where that rounds to pi; + 0.0 makes a -0.0 the 0.0 % gives."""
    t = np.where(turn < 0.0, turn + _PI, turn + 0.0)
    t = np.where(t >= _PI, 0.0, t)
    out: Floats = np.where(open_[:, None, None], np.where(t <= _PI - t, t, t - _PI), turn)
    return out


def edge_moves(
    us: Sequence[Place],
    vs: Sequence[Place],
    dx: Floats,
    dy: Floats,
    phi: Floats,
    boxes: Sequence[Box],
    params: CostParams,
    *,
    costs_only: bool = False,
) -> MoveColumns:
    """moves(us[e], vs[e], moved_points(vs[e].points, dx[e], dy[e], phi[e]), dx[e], dy[e], phi[e],
    boxes[e], params) for every edge e, as columns; with costs_only, the costs alone (the other
    fields empty: a batch core prices moves, it never carries them)."""
    n = len(us)
    empty = np.zeros((0, BINS, BINS))
    if n == 0:
        return MoveColumns(empty, np.zeros((0, BINS, BINS), np.int8), empty, empty)
    up, vp = _Places(us), _Places(vs)
    iu, iv = up.index, vp.index
    dx_l, dy_l, phi_l = dx.tolist(), dy.tolist(), phi.tolist()
    a = np.array([b.a for b in boxes], float)
    b = np.array([b.b for b in boxes], float)
    # per edge, as moves._cells has them: Python floats, math where it calls math
    if params.metric is Metric.HOPS:
        d = np.ones(n)
    else:
        d = np.fromiter(map(math.hypot, dx_l, dy_l), float, n)
    c = np.where(vp.free[iv], 1.0, params.alpha)
    translation = c * params.force * d
    reach = np.fromiter(map(math.hypot, a.tolist(), b.tolist()), float, n)
    cos_phi = np.fromiter(map(math.cos, phi_l), float, n)
    sin_phi = np.fromiter(map(math.sin, phi_l), float, n)

    # every point of u and of v (moved_points: in u's frame), per edge
    ue, uk = _segments(up.count[iu])
    ux, uy = up.x[up.start[iu][ue] + uk], up.y[up.start[iu][ue] + uk]
    ve, vk = _segments(vp.count[iv])
    px, py = vp.x[vp.start[iv][ve] + vk], vp.y[vp.start[iv][ve] + vk]
    vx = dx[ve] + cos_phi[ve] * px - sin_phi[ve] * py
    vy = dy[ve] + sin_phi[ve] * px + cos_phi[ve] * py

    # moves._near: the points a box on the segment can meet; an edge with one too close has no move
    qe = np.concatenate([ue, ve])
    order = np.argsort(qe, kind="stable")
    qe, qx, qy = qe[order], np.concatenate([ux, vx])[order], np.concatenate([uy, vy])[order]
    ex, ey = dx[qe], dy[qe]
    ll = ex * ex + ey * ey
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(ll == 0.0, 0.0, np.clip((qx * ex + qy * ey) / ll, 0.0, 1.0))
    dist = np.hypot(qx - t * ex, qy - t * ey)
    dead = _any_by(qe, dist < b[qe] * (1.0 - 1e-9), n)
    r_q = reach[qe]
    near = dist <= r_q
    for k in np.flatnonzero(np.abs(dist - r_q) <= 1e-9 * r_q).tolist():
        e = int(qe[k])
        near[k] = _segment_distance((float(qx[k]), float(qy[k])), dx_l[e], dy_l[e]) <= reach[e]
    near &= ~dead[qe]
    ne, nx, ny = qe[near], qx[near], qy[near]

    # the turns in place: each robot's own gaps, unless the other's points block headings too
    u_lo, u_hi, u_open = up.lo[iu], up.hi[iu], up.open[iu]
    u_gap, u_unr = up.gap[iu], up.unrolled[iu]
    v_lo, v_hi, v_open = vp.lo[iv], vp.hi[iv], vp.open[iv]
    v_gap, v_unr = vp.gap[iv], vp.unrolled[iv]
    slack = reach * (1.0 + 1e-6)  # a candidate for the scalar test, which decides
    in_u_reach = np.hypot(vx, vy) <= slack[ve]
    in_v_reach = np.hypot(ux - dx[ue], uy - dy[ue]) <= slack[ue]
    at_u_side = _any_by(ve, in_u_reach, n) & ~dead
    at_v_side = _any_by(ue, in_v_reach, n) & ~dead
    v_start, u_start = np.zeros(n + 1, np.int64), np.zeros(n + 1, np.int64)
    np.cumsum(vp.count[iv], out=v_start[1:])
    np.cumsum(up.count[iu], out=u_start[1:])
    # (only the candidates go to it: a point out of reach blocks no heading, and the arcs are merged
    # sorted, so that neither the others nor the order change what it says)
    u_lo, u_hi, u_open, u_gap, u_unr = _retouched(
        np.flatnonzero(at_u_side).tolist(),
        lambda e: _turning(us[e], _pairs(vx, vy, v_start[e], v_start[e + 1], in_u_reach), boxes[e]),
        (u_lo, u_hi, u_open, u_gap, u_unr),
    )
    v_lo, v_hi, v_open, v_gap, v_unr = _retouched(
        np.flatnonzero(at_v_side).tolist(),
        lambda e: _turning(
            vs[e],
            _into(_pairs(ux, uy, u_start[e], u_start[e + 1], in_v_reach), dx_l[e], dy_l[e], phi_l[e]),
            boxes[e],
        ),
        (v_lo, v_hi, v_open, v_gap, v_unr),
    )

    # which translations are clear (place.sweeps_clear): at v's headings in u's frame, at u's own
    at_u = _mod_pi(vp.headings[iv] + phi[:, None])  # [e][h'] v's bin h' in u's frame
    u_head = up.headings[iu]
    thetas = np.concatenate([at_u, u_head], axis=1)  # (E, 2 BINS)
    flat = thetas.ravel().tolist()
    ct = np.fromiter(map(math.cos, flat), float, len(flat)).reshape(thetas.shape)
    st = np.fromiter(map(math.sin, flat), float, len(flat)).reshape(thetas.shape)
    blocked = _any_by(ne, _sweep_hits(nx, ny, ct[ne], st[ne], dx[ne], dy[ne], a[ne], b[ne]), n)
    clear = ~blocked

    # option A ends its turn at u in h' (if that translation is clear), B starts its turn at v from h
    e_gap, e_t = _locate(u_lo, u_hi, u_open, at_u)
    e_gap = np.where(clear[:, :BINS] & vp.fitting[iv], e_gap, -1)
    e_t = np.where(e_gap >= 0, e_t, 0.0)
    s_gap, s_t = _locate(v_lo, v_hi, v_open, u_head - phi[:, None])
    s_gap = np.where(clear[:, BINS:] & up.fitting[iu], s_gap, -1)
    s_t = np.where(s_gap >= 0, s_t, 0.0)
    a_ok = (u_gap[:, :, None] >= 0) & (u_gap[:, :, None] == e_gap[:, None, :])
    b_ok = (s_gap[:, :, None] >= 0) & (s_gap[:, :, None] == v_gap[:, None, :])
    turn_a = _turns(u_open, e_t[:, None, :] - u_unr[:, :, None])
    turn_b = _turns(v_open, v_unr[:, None, :] - s_t[:, :, None])
    use_b = b_ok & (~a_ok | (np.abs(turn_b) < np.abs(turn_a)))
    ab_turn = np.where(use_b, turn_b, turn_a)
    ab_cost = translation[:, None, None] + params.torque * np.abs(ab_turn)

    live = up.fitting[iu][:, :, None] & vp.fitting[iv][:, None, :] & ~dead[:, None, None]
    taken = live & (a_ok | b_ok)
    cost = np.where(taken, ab_cost, np.nan)
    option, turn, heading = empty.astype(np.int8), empty, empty
    if not costs_only:
        turn = np.where(taken, ab_turn, 0.0)
        option = np.where(taken, np.where(use_b, _B, _A), 0).astype(np.int8)
        heading = np.where(taken, np.where(use_b, u_head[:, :, None], at_u[:, None, :]), 0.0)

    # option C where neither is admitted: the shorter screw if it is clear, else the longer
    se, sh, sh2 = np.nonzero(live & ~(a_ok | b_ok))
    start, end = u_head[se, sh], at_u[se, sh2]
    short = np.remainder(end - start + _PI / 2, _PI) - _PI / 2
    done = np.zeros(len(se), bool)
    for screw in (short, short - np.copysign(_PI, short)):
        todo = np.flatnonzero(~done & (screw != 0.0))
        ok = _screws_clear(ne, nx, ny, se[todo], start[todo], screw[todo], dx, dy, a, b, n)
        hit = todo[ok]
        e_, h_, h2_ = se[hit], sh[hit], sh2[hit]
        cost[e_, h_, h2_] = translation[e_] + params.torque * np.abs(screw[hit])
        if not costs_only:
            option[e_, h_, h2_] = _C
            turn[e_, h_, h2_] = screw[hit]
            heading[e_, h_, h2_] = start[hit]
        done[hit] = True
    return MoveColumns(cost, option, turn, heading)


def _pairs(x: Floats, y: Floats, lo: int, hi: int, keep: Bools) -> tuple[tuple[float, float], ...]:
    """The points lo..hi of (x, y) that `keep` keeps, as Python floats."""
    k = keep[lo:hi]
    return tuple(zip(x[lo:hi][k].tolist(), y[lo:hi][k].tolist(), strict=True))


def _retouched(
    edges: list[int],
    scalar: Callable[[int], tuple[Gaps, Sequence[Where]]],
    cols: tuple[Floats, Floats, Bools, Ints, Floats],
) -> tuple[Floats, Floats, Bools, Ints, Floats]:
    """The gap columns with the rows of `edges` replaced by the scalar _turning's answer there."""
    lo, hi, open_, gap, unrolled = cols
    if not edges:
        return cols
    got = [scalar(e) for e in edges]
    new_lo, new_hi = _gap_rows([g for g, _ in got])
    width = max(lo.shape[1], new_lo.shape[1])
    lo, hi = _widened(lo, width), _widened(hi, width)
    open_, gap, unrolled = open_.copy(), gap.copy(), unrolled.copy()
    rows = np.array(edges, np.int64)
    lo[rows], hi[rows] = _widened(new_lo, width), _widened(new_hi, width)
    open_[rows] = [g is None for g, _ in got]
    gap[rows], unrolled[rows] = _where_rows([w for _, w in got])
    return lo, hi, open_, gap, unrolled


def _widened(cols: Floats, width: int) -> Floats:
    if cols.shape[1] >= width:
        return cols.copy()
    out = np.full((len(cols), width), np.nan)
    out[:, : cols.shape[1]] = cols
    return out


def _sweep_hits(
    x: Floats, y: Floats, c: Floats, s: Floats, dx: Floats, dy: Floats, a: Floats, b: Floats
) -> Bools:
    """place.sweeps_clear's test per (point, heading): is point (x, y) inside the box at the heading
    (cos c, sin s: (points, headings)) swept from the origin to (dx, dy)? The same operations."""
    x, y, dx, dy = x[:, None], y[:, None], dx[:, None], dy[:, None]
    lo, hi = np.zeros(c.shape), np.ones(c.shape)
    inside = np.ones(c.shape, bool)
    for qq, e, half in ((c * x + s * y, c * dx + s * dy, a), (-s * x + c * y, -s * dx + c * dy, b)):
        half = half[:, None]
        moving = e != 0.0
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # a subnormal e: t at +-inf
            t1, t2 = (qq - half) / e, (qq + half) / e
        lo = np.where(moving, np.maximum(lo, np.minimum(t1, t2)), lo)
        hi = np.where(moving, np.minimum(hi, np.maximum(t1, t2)), hi)
        inside &= moving | (np.abs(qq) <= half)
    out: Bools = inside & (lo <= hi)
    return out


def _screws_clear(
    ne: Ints,
    nx: Floats,
    ny: Floats,
    edge: Ints,
    theta: Floats,
    turn: Floats,
    dx: Floats,
    dy: Floats,
    a: Floats,
    b: Floats,
    n: int,
) -> Bools:
    """place.screw_clear(near points of edge[i], box, theta[i], turn[i], dx, dy) for every screw i:
    the same samples and the same test of each, every 16th sample of every screw first (where most
    fail), then the rest of those still clear."""
    m = len(edge)
    if m == 0:
        return np.zeros(0, bool)
    starts = np.searchsorted(ne, np.arange(n + 1, dtype=np.int64))
    count = (starts[1:] - starts[:-1])[edge]
    far = np.zeros(n)
    if len(ne):
        reach = np.maximum(np.hypot(nx, ny), np.hypot(nx - dx[ne], ny - dy[ne]))
        np.maximum.at(far, ne, reach)
    # speed per unit s, as screw_clear has it: math.hypot, Python floats
    e_l, t_l = edge.tolist(), turn.tolist()
    dx_l, dy_l, far_l = dx.tolist(), dy.tolist(), far.tolist()
    speed = np.array(
        [math.hypot(dx_l[e], dy_l[e]) + abs(t) * far_l[e] for e, t in zip(e_l, t_l, strict=True)]
    )
    samples = np.maximum(1, np.ceil(speed / (2.0 * SCREW_STEP)).astype(np.int64))
    grow = speed / (2.0 * samples)
    screws = _Screws(starts[edge], count, samples, theta, turn, dx[edge], dy[edge], a[edge], b[edge], grow)
    clear: Bools = count == 0
    todo = np.flatnonzero(~clear)
    for stride in (64, 16, 4, 0):
        hit, maybe = screws.hits(todo, stride, nx, ny)
        clear[todo[~hit & ~maybe]] = True
        todo = todo[~hit & maybe]
    return clear


class _Screws(NamedTuple):
    """Screws to test, per screw: its edge's near points (from, count), its samples, heading, turn,
    translation, the box's half extents and its growth by the screw's step (screw_clear's).

    screw_clear's answer is whether any of its samples holds a point in the grown box. Stages of
    samples find it with less work: every 64th (and the last), every 16th, every 4th (each with the
    last), then the others. A hit at any of them is one of screw_clear's, so it is refused. And a stage proves the
    screw clear where no point comes within the box grown m + 1 times the step (m its stride): the
    samples are 2 * grow apart in how far a point moves relative to the box (at most `speed` per unit
    of s, as screw_clear bounds it), so each of screw_clear's samples lies within m * grow of one of
    the stage's, and a point in the grown box at that sample would be in the box grown (m + 1) times
    at the stage's (plus 1e-9 m, far above the floats' rounding). Only the screws neither refused nor
    proven clear go on; the last stage decides the rest."""

    start: Ints
    points: Ints
    samples: Ints
    theta: Floats
    turn: Floats
    dx: Floats
    dy: Floats
    a: Floats
    b: Floats
    grow: Floats

    def hits(self, which: Ints, stride: int, nx: Floats, ny: Floats) -> tuple[Bools, Bools]:
        """Per screw: does a sample of this stage (every stride-th and the last; 0: the i % 4 != 0)
        hold a point in the grown box (a hit), or in the box grown stride + 1 times (maybe)?"""
        hit, maybe = np.zeros(len(which), bool), np.zeros(len(which), bool)
        count = self.points[which]
        for p in np.unique(count).tolist():
            group = np.flatnonzero(count == p)
            steps = self.samples[which[group]]
            per = steps // stride + 1 + (steps % stride != 0) if stride else steps - steps // 4
            bounds = np.concatenate([[0], np.cumsum(per)])
            lo = 0
            while lo < len(group):
                hi = max(lo + 1, int(np.searchsorted(bounds, bounds[lo] + _CHUNK // p, side="right")) - 1)
                part = group[lo:hi]
                hit[part], maybe[part] = self._grid(which[part], per[lo:hi], stride, p, nx, ny)
                lo = hi
        return hit, maybe

    def _grid(
        self, which: Ints, per: Ints, stride: int, p: int, nx: Floats, ny: Floats
    ) -> tuple[Bools, Bools]:
        """screw_clear's test at these screws' samples of the stage (rows) and their p points."""
        row, j = _segments(per)
        s = which[row]
        steps = self.samples[s]
        if stride:
            idx = np.minimum(j * stride, steps)  # ..., and the last where it is not a stride-th
        else:
            idx = j + j // 3 + 1  # the i with i % 4 != 0, in order
        # np.linspace(0, 1, steps + 1)[idx]: i * (1 / steps), its last exactly 1
        k = np.where(idx == steps, 1.0, idx * (1.0 / steps))
        th = self.theta[s] + self.turn[s] * k
        c, sn = np.cos(th)[:, None], np.sin(th)[:, None]
        at = self.start[s][:, None] + np.arange(p, dtype=np.int64)
        px = nx[at] - (k * self.dx[s])[:, None]
        py = ny[at] - (k * self.dy[s])[:, None]
        along, across = np.abs(c * px + sn * py), np.abs(-sn * px + c * py)
        g = self.grow[s]
        a, b = self.a[s], self.b[s]
        inside = (along <= (a + g)[:, None]) & (across <= (b + g)[:, None])
        hit, maybe = np.zeros(len(which), bool), np.zeros(len(which), bool)
        hit[row[inside.any(axis=1)]] = True
        if stride:
            wide = (stride + 1) * g + 1e-9
            near = (along <= (a + wide)[:, None]) & (across <= (b + wide)[:, None])
            maybe[row[near.any(axis=1)]] = True
        return hit, maybe


def edge_move_costs(
    us: Sequence[Place],
    vs: Sequence[Place],
    dx: Floats,
    dy: Floats,
    phi: Floats,
    boxes: Sequence[Box],
    params: CostParams,
) -> Floats:
    """move_costs() of every edge: edge_moves' costs [e][h][h'], NaN for no move."""
    return edge_moves(us, vs, dx, dy, phi, boxes, params, costs_only=True).cost
