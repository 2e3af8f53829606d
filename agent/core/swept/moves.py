"""The swept transport model (cost.model "swept"): the object's heading is part of the plan.

The paper's model asks only whether a disk fits at each robot, and charges a worst-case pi/2 for any
turn into SM space; the object it plans for can still hit walls along a link or while turning. Here
the tree is over (robot, heading bin), and a move between two such states is admitted only when the
rectangle really gets from one to the other past the obstacle points the two robots' range scans saw.
Everything is in one robot's own frame, as in the rest of the core: a heading in v's frame is
h' + phi in u's frame, phi being v's heading relative to u's.

The geometry, with the box inflated by the scan's margin m on every side (half extents a, b):
- a point at polar (r, beta) blocks heading theta iff |r cos(beta - theta)| <= a and
  |r sin(beta - theta)| <= b; the blocked headings of one point are at most two arcs mod pi, found in
  closed form, and a robot's blocked set is their union;
- a rotation in place from a to b must sweep an arc free of blocked headings, and costs its length;
  a move's turn, at u or at v, must miss both robots' points (u's heading blocked by v's points too,
  and v's by u's), as its translation does;
- a translation at heading theta from u to v must leave the box swept along the segment (a convex
  hexagon: the Minkowski sum of box and segment) free of u's and v's points;
- a screw (option C: the box turns while it translates, linearly with the distance) is checked at
  samples close enough that no point moves more than SCREW_STEP relative to the box between two, with
  the box grown by that much (screw_clear).

Each robot's BINS headings are the uniform k * pi / BINS except where a free gap narrower than the
bin spacing holds none of them: then the nearest blocked bin is moved to the gap's middle
(heading_bins). In a corridor that leaves the box a few degrees of play, or a door it just fits
through, the robot holds a heading at all only so.

Why an admitted plan does not touch what the robots cannot see. Every test runs against the box
inflated by the scan's margin (scan_margin: its resolution r, and the 3 sigma at which the world
truncates a beam's noise) on every side. Each test of a state or a move is exact for the inflated box
(the blocked arcs in closed form, the translation's hexagon by its slab test) or errs toward refusing
(the screw's samples), so an admitted pose is clear of every sensed point by the margin. That keeps it
off the walls between the points where the scans resolve them to r: the world checks it on ground
truth before a run and refuses a world where they do not (sim_world/resolution.py, whose docstring has
the argument). Choosing which headings a robot holds (heading_bins) changes nothing of this: a moved
bin is tested like any other. The target of the issue, every planned path collision-free on ground
truth, is checked on every shipped world and on generated ones (tests/test_section5.py), and every
tree move of random sharp worlds (tests/test_resolution.py).
docs/scenario-format.md ("The swept model") states the rules for users.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from agent.core.geometry import mod_pi
from agent.core.swept.place import (
    BINS,
    Box,
    Gaps,
    Place,
    Point,
    Where,
    free_gaps,
    locate,
    merge_arcs,
    moved_points,
    neighbour_pose,
    point_blocks,
    screw_clear,
    sweeps_clear,
)
from agent.core.types import CostParams, Metric, NeighborObs


class Move(NamedTuple):
    """An admissible move (u, h) -> (v, h'): its cost and how it goes."""

    cost: float
    # "A": turn at u, then translate; "B": translate, then turn at v; "C": turn while translating
    option: str
    turn: float  # [rad] signed rotation (counter-clockwise positive), |turn| is charged
    heading: float  # [rad] the translation's heading (C: at its start), in u's frame


Moves = tuple[tuple[Move | None, ...], ...]  # [h][h'] for every bin pair


class _Cells(NamedTuple):
    """What moves() works out for every (h, h') cell of one edge at once, before any cell's record."""

    cost: npt.NDArray[np.float64]  # [h][h'] of A or B, where `admitted`
    turn: npt.NDArray[np.float64]  # [h][h'] [rad] the signed rotation of that option
    by_b: npt.NDArray[np.bool_]  # [h][h'] B rather than A
    admitted: npt.NDArray[np.bool_]  # [h][h'] A or B admitted
    at_u: list[float]  # [h'] v's bin h' in u's frame [rad]
    near: npt.NDArray[np.float64]  # the points a box on the edge can meet
    translation: float  # c * F * d
    torque: float


def _cells(
    u: Place,
    v: Place,
    v_points: Sequence[Point],
    dx: float,
    dy: float,
    phi: float,
    box: Box,
    params: CostParams,
) -> _Cells | None:
    """moves()' options A and B for every cell as arrays; None where no move passes at all."""
    d = 1.0 if params.metric is Metric.HOPS else math.hypot(dx, dy)
    c = 1.0 if v.turns_freely else params.alpha
    translation = c * params.force * d
    near = _near(u.points, v_points, dx, dy, box)
    if near is None:
        return None
    # A turn in place must miss what either robot saw, as the translation does: at u against v's
    # points too, at v against u's.
    u_gaps, u_bins = _turning(u, v_points, box)
    v_gaps, v_bins = _turning(v, _into(u.points, dx, dy, phi), box)
    # Where each turn starts or ends among the free gaps, and which translations are clear, once per
    # edge: a None rules a whole column (option A, by h') or row (option B, by h) out.
    at_u = [mod_pi(h2 + phi) for h2 in v.headings]  # h' in u's frame
    clear = sweeps_clear(
        near, box, [at_u[h2] for h2 in v.fitting] + [u.headings[h] for h in u.fitting], dx, dy
    )
    ends_at_u: list[Where] = [None] * BINS  # option A: turn at u into h', translate at it
    for h2, ok in zip(v.fitting, clear, strict=False):
        ends_at_u[h2] = locate(u_gaps, at_u[h2]) if ok else None
    starts_at_v: list[Where] = [None] * BINS  # option B: translate at h, turn at v from it
    for h, ok in zip(u.fitting, clear[len(v.fitting) :], strict=True):
        starts_at_v[h] = locate(v_gaps, u.headings[h] - phi) if ok else None
    # every (h, h') at once: A turns in u's gap from h to h', B in v's from h to h'
    ug, ut = _located(u_bins)
    eg, et = _located(ends_at_u)
    sg, st = _located(starts_at_v)
    vg, vt = _located(v_bins)
    a_ok = (ug[:, None] >= 0) & (ug[:, None] == eg[None, :])
    b_ok = (sg[:, None] >= 0) & (sg[:, None] == vg[None, :])
    turn_a = _turns(u_gaps, et[None, :] - ut[:, None])
    turn_b = _turns(v_gaps, vt[None, :] - st[:, None])
    use_b = b_ok & (~a_ok | (np.abs(turn_b) < np.abs(turn_a)))
    turn = np.where(use_b, turn_b, turn_a)
    cost = translation + params.torque * np.abs(turn)
    return _Cells(cost, turn, use_b, a_ok | b_ok, at_u, near, translation, params.torque)


def moves(
    u: Place,
    v: Place,
    v_points: Sequence[Point],
    dx: float,
    dy: float,
    phi: float,
    box: Box,
    params: CostParams,
) -> Moves:
    """Every move from u's bins to v's, v sitting at (dx, dy) in u's frame with heading phi relative to
    u's and v_points being v's points turned into u's frame (moved_points).

    (A) turns at u from h to h' + phi and translates at that heading; (B) translates at h and turns at
    v from h - phi to h'; (C), only where neither A nor B is admitted, turns from h to h' + phi while
    it translates, the shorter way round or else the longer (screw_clear). A move is admitted if one
    is; its cost is c*F*d + tau*|turn| of the one that turns less (A, then B, on a tie), with
    c = alpha unless the object can turn all round at v. C is what gets the box past a corner into a
    robot where it fits at a few headings only, none of them clear of the corner (a door in a wall).
    """
    cells = _cells(u, v, v_points, dx, dy, phi, box, params)
    if cells is None:
        return _NO_MOVES
    at_u = cells.at_u
    cost, turns, admitted, by_b = (
        cells.cost.tolist(),
        cells.turn.tolist(),
        cells.admitted.tolist(),
        cells.by_b.tolist(),
    )
    new = tuple.__new__  # Move(...) without the named constructor's call, half the cost of a cell
    table: list[tuple[Move | None, ...]] = []
    for h, heading in enumerate(u.headings):
        if u.bins[h] is None:
            table.append(_NO_MOVES[h])
            continue
        row: list[Move | None] = [None] * BINS
        costs, turned, ok, b_first = cost[h], turns[h], admitted[h], by_b[h]
        for h2 in v.fitting:
            if not ok[h2]:
                row[h2] = _screw(cells.near, box, heading, at_u[h2], dx, dy, cells.translation, cells.torque)
            elif b_first[h2]:
                row[h2] = new(Move, (costs[h2], "B", turned[h2], heading))
            else:
                row[h2] = new(Move, (costs[h2], "A", turned[h2], at_u[h2]))
        table.append(tuple(row))
    return tuple(table)


def move_costs(
    u: Place,
    v: Place,
    v_points: Sequence[Point],
    dx: float,
    dy: float,
    phi: float,
    box: Box,
    params: CostParams,
) -> npt.NDArray[np.float64]:
    """moves()' costs alone, [h][h'] with NaN for no move: what a Bellman-Ford step reads of a table,
    without a record per cell (the same cells, the same arithmetic)."""
    out = np.full((BINS, BINS), math.nan)
    cells = _cells(u, v, v_points, dx, dy, phi, box, params)
    if cells is None:
        return out
    rows = np.array([b is not None for b in u.bins])
    cols = np.zeros(BINS, dtype=bool)
    cols[list(v.fitting)] = True
    live = rows[:, None] & cols[None, :]
    taken = live & cells.admitted
    out[taken] = cells.cost[taken]
    for h, h2 in zip(*np.nonzero(live & ~cells.admitted), strict=True):
        m = _screw(cells.near, box, u.headings[h], cells.at_u[h2], dx, dy, cells.translation, cells.torque)
        if m is not None:
            out[h, h2] = m.cost
    return out


_NO_MOVES: Moves = ((None,) * BINS,) * BINS


def neighbour_moves(u: Place, v: Place, nb: NeighborObs, box: Box, params: CostParams) -> Moves:
    """moves() into the neighbour nb of u's reading, whose place v comes from its beams."""
    dx, dy, phi = neighbour_pose(nb)
    return moves(u, v, moved_points(v.points, dx, dy, phi), dx, dy, phi, box, params)


def neighbour_move_costs(
    u: Place, v: Place, nb: NeighborObs, box: Box, params: CostParams
) -> npt.NDArray[np.float64]:
    """move_costs() into the neighbour nb of u's reading, whose place v comes from its beams."""
    dx, dy, phi = neighbour_pose(nb)
    return move_costs(u, v, moved_points(v.points, dx, dy, phi), dx, dy, phi, box, params)


def _turning(own: Place, others: Sequence[Point], box: Box) -> tuple[Gaps, Sequence[Where]]:
    """The free gaps of a turn in place at `own` and its bins located among them, once the other
    robot's points (in own's frame) block headings too; own's own where none of them is in reach."""
    extra = [arc for x, y in others for arc in point_blocks(x, y, box)]
    if not extra:
        return own.gaps, own.bins
    gaps = free_gaps(merge_arcs([*own.blocked, *extra]))
    return gaps, [locate(gaps, h) for h in own.headings]


def _into(points: Sequence[Point], dx: float, dy: float, phi: float) -> tuple[Point, ...]:
    """Our points in the frame of a robot at (dx, dy) whose heading is phi relative to ours
    (moved_points' inverse)."""
    c, s = math.cos(phi), math.sin(phi)
    return tuple((c * (x - dx) + s * (y - dy), -s * (x - dx) + c * (y - dy)) for x, y in points)


def _located(where: Sequence[Where]) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]]:
    """Located headings as arrays: the gap (-1 for a blocked heading) and the unrolled heading."""
    return (
        np.array([-1 if w is None else w[0] for w in where], dtype=np.int64),
        np.array([0.0 if w is None else w[1] for w in where], dtype=float),
    )


def _turns(gaps: Gaps, turn: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """turn_between's turns from unrolled differences within one gap: as they are inside a gap; where
    nothing is blocked, the shorter way round (counter-clockwise on a tie)."""
    if gaps is not None:
        return turn
    t = np.remainder(turn, math.pi)  # mod_pi, element by element
    t = np.where(t >= math.pi, 0.0, t)
    return np.where(t <= math.pi - t, t, t - math.pi)


def _near(
    u_points: Sequence[Point], v_points: Sequence[Point], dx: float, dy: float, box: Box
) -> npt.NDArray[np.float64] | None:
    """The points of u and v (in u's frame) that a box centred on the segment from the origin to
    (dx, dy) can meet, those within its reach of the segment; None if one is within its half width
    of the segment, inside the box wherever it goes, so that no move passes at all."""
    q = np.array([*u_points, *v_points], dtype=float).reshape(-1, 2)
    ll = dx * dx + dy * dy
    t = np.zeros(len(q)) if ll == 0.0 else np.clip((q[:, 0] * dx + q[:, 1] * dy) / ll, 0.0, 1.0)
    dist = np.hypot(q[:, 0] - t * dx, q[:, 1] - t * dy)
    if np.any(dist < box.b * (1.0 - 1e-9)):  # clear of float noise at the boundary
        return None
    reach = math.hypot(box.a, box.b)
    near = dist <= reach
    # within rounding of the reach, decide as the scalar distance does, so that no output depends on it
    for k in np.flatnonzero(np.abs(dist - reach) <= 1e-9 * reach).tolist():
        near[k] = _segment_distance((float(q[k, 0]), float(q[k, 1])), dx, dy) <= reach
    return q[near]


def _screw(
    near: npt.ArrayLike,
    box: Box,
    start: float,
    end: float,
    dx: float,
    dy: float,
    translation: float,
    torque: float,
) -> Move | None:
    """Option C from heading start to end [rad, u's frame]: the shorter turn if it is clear, else the
    longer; None if neither is (a turn of 0 is option A's translation, already refused)."""
    short = (end - start + math.pi / 2) % math.pi - math.pi / 2  # in [-pi/2, pi/2)
    for turn in (short, short - math.copysign(math.pi, short)):
        if turn != 0.0 and screw_clear(near, box, start, turn, dx, dy):
            return Move(translation + torque * abs(turn), "C", turn, start)
    return None


def _segment_distance(q: Point, dx: float, dy: float) -> float:
    """Distance [m] from q to the segment from the origin to (dx, dy)."""
    ll = dx * dx + dy * dy
    t = 0.0 if ll == 0.0 else min(1.0, max(0.0, (q[0] * dx + q[1] * dy) / ll))
    return math.hypot(q[0] - t * dx, q[1] - t * dy)


def move_motion(
    start: tuple[float, float],
    end: tuple[float, float],
    move: Move,
    heading_from: float,
    *,
    max_step: float = 0.02,
    max_turn: float = 0.035,
) -> list[tuple[float, float, float]]:
    """The object's poses (x, y, theta) along one move, in whatever frame start, end and headings are
    given (the observer's: global), first and last included, consecutive ones at most max_step [m] and
    max_turn [rad] apart. heading_from is the heading at start in that frame; the move's turn and
    option say how it turns and where (C: all the way, linearly with the distance). theta is given mod pi, in [0, pi)."""
    (x0, y0), (x1, y1) = start, end
    turns = max(1, math.ceil(abs(move.turn) / max_turn))
    steps = max(1, math.ceil(math.hypot(x1 - x0, y1 - y0) / max_step))
    if move.option == "C":
        n = max(turns, steps)
        return [
            (x0 + (x1 - x0) * i / n, y0 + (y1 - y0) * i / n, mod_pi(heading_from + move.turn * i / n))
            for i in range(n + 1)
        ]
    travel = heading_from + move.turn if move.option == "A" else heading_from
    poses: list[tuple[float, float, float]] = [(x0, y0, mod_pi(heading_from))]
    if move.option == "A":
        poses += [(x0, y0, mod_pi(heading_from + move.turn * i / turns)) for i in range(1, turns + 1)]
    poses += [
        (x0 + (x1 - x0) * i / steps, y0 + (y1 - y0) * i / steps, mod_pi(travel)) for i in range(1, steps + 1)
    ]
    if move.option == "B":
        poses += [(x1, y1, mod_pi(heading_from + move.turn * i / turns)) for i in range(1, turns + 1)]
    return poses
