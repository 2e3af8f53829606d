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
- a translation at heading theta from u to v must leave the box swept along the segment (a convex
  hexagon: the Minkowski sum of box and segment) free of u's and v's points.
docs/scenario-format.md ("The swept model") states the rules for users.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

from agent.core.classify import theta_d as paper_theta_d
from agent.core.geometry import delta, mod_pi
from agent.core.types import CostParams, Metric, ObjectSpec, SafetyClass

BINS = 12  # H: heading bins over [0, pi)
BIN_WIDTH = math.pi / BINS  # [rad]
HEADINGS = tuple(k * BIN_WIDTH for k in range(BINS))  # h_k [rad] in the robot's own frame

Point = tuple[float, float]  # [m] in one robot's own frame
Interval = tuple[float, float]  # [rad] a closed arc of headings lo <= hi within [0, pi]


def scan_margin(beams: int, max_range: float, noise: float) -> float:
    """[m] how far the box is inflated on every side: a wall between two adjacent beams can come no
    closer unseen than the chord they leave open, and noise shortens a beam by up to 3 sigma."""
    return (max_range * math.sin(math.pi / beams) if beams else 0.0) + 3.0 * noise


@dataclass(frozen=True)
class Box:
    """The object's footprint as every test sees it: half extents [m] after the margin."""

    a: float  # along the object's long axis
    b: float  # across it

    @classmethod
    def inflated(cls, obj: ObjectSpec, margin: float) -> Box:
        return cls(obj.length / 2.0 + margin, obj.width / 2.0 + margin)


# What a robot without a scan takes as its points: one on itself blocks every heading, so it holds
# none and no move passes through it; knowing nothing of its surroundings, it cannot vouch for any.
BLIND: tuple[Point, ...] = ((0.0, 0.0),)


def scan_points(scan: Sequence[float], max_range: float) -> tuple[Point, ...]:
    """The obstacle points of one scan in the scanning robot's frame: every beam that hit something
    (beam k looks along 2*pi*k/len(scan), a beam of max_range saw nothing); BLIND without a scan."""
    if not scan:
        return BLIND
    n = len(scan)
    step = 2.0 * math.pi / n
    return tuple(
        (r * math.cos(k * step), r * math.sin(k * step)) for k, r in enumerate(scan) if r < max_range
    )


def moved_points(points: Sequence[Point], dx: float, dy: float, phi: float) -> tuple[Point, ...]:
    """Points of a robot at (dx, dy) whose heading is phi relative to ours, turned into our frame."""
    c, s = math.cos(phi), math.sin(phi)
    return tuple((dx + c * x - s * y, dy + s * x + c * y) for x, y in points)


def _arcs(lo: float, hi: float) -> list[Interval]:
    """The heading arc [lo, hi] (hi - lo <= pi) as closed intervals within [0, pi]."""
    start = mod_pi(lo)
    end = start + (hi - lo)
    if end < math.pi:
        return [(start, end)]
    # it crosses pi = 0: both ends of the range hold it, so the wrap point is blocked from either side
    return [(start, math.pi), (0.0, end - math.pi)]


def point_blocks(x: float, y: float, box: Box) -> list[Interval]:
    """The headings [rad, within [0, pi]] at which the box centred on the origin holds point (x, y)."""
    r = math.hypot(x, y)
    if r > math.hypot(box.a, box.b):
        return []
    if r <= box.b:
        return [(0.0, math.pi)]
    beta = math.atan2(y, x)
    # With psi = beta - theta (mod pi, in [-pi/2, pi/2]): |sin psi| <= b/r and |cos psi| <= a/r.
    s = math.asin(box.b / r)
    c = math.acos(box.a / r) if r > box.a else 0.0
    if c > s:  # float noise at the corner radius
        return []
    if c == 0.0:
        return _arcs(beta - s, beta + s)
    return _arcs(beta - s, beta - c) + _arcs(beta + c, beta + s)


def blocked_headings(points: Sequence[Point], box: Box) -> tuple[Interval, ...]:
    """The union of every point's blocked headings, as sorted disjoint closed intervals in [0, pi]."""
    arcs = sorted(arc for x, y in points for arc in point_blocks(x, y, box))
    merged: list[Interval] = []
    for lo, hi in arcs:
        if merged and lo <= merged[-1][1]:
            if hi > merged[-1][1]:
                merged[-1] = (merged[-1][0], hi)
        else:
            merged.append((lo, hi))
    return tuple(merged)


Gaps = tuple[Interval, ...] | None  # the free headings between blocked ones; None: all are free
Where = tuple[int, float] | None  # (which gap, the heading unrolled into it); None: a blocked heading


def free_gaps(blocked: Sequence[Interval]) -> Gaps:
    """The open arcs of headings between the blocked intervals, unrolled: the last one, across pi = 0,
    runs past pi. Two headings can be turned between in place iff they lie in the same gap."""
    if not blocked:
        return None
    gaps = [(hi, lo) for (_, hi), (lo, _) in itertools.pairwise(blocked)]
    gaps.append((blocked[-1][1], blocked[0][0] + math.pi))
    return tuple((lo, hi) for lo, hi in gaps if lo < hi)


def locate(gaps: Gaps, theta: float) -> Where:
    """Which free gap heading theta [rad, any] lies in, and theta unrolled into it."""
    t = mod_pi(theta)
    if gaps is None:
        return (0, t)
    for k, (lo, hi) in enumerate(gaps):
        if lo < t < hi:
            return (k, t)
        if lo < t + math.pi < hi:
            return (k, t + math.pi)
    return None


def fits(blocked: Sequence[Interval], theta: float) -> bool:
    """True if heading theta [rad, any] is blocked by none of the intervals."""
    return locate(free_gaps(blocked), theta) is not None


def turn_between(gaps: Gaps, start: Where, end: Where) -> float | None:
    """The signed turn [rad] (counter-clockwise positive) in place from one located heading to
    another, None if no free arc joins them. Inside a gap the arc within it is the only free one;
    where nothing is blocked both are, and the shorter is taken (counter-clockwise on a tie)."""
    if start is None or end is None or start[0] != end[0]:
        return None
    turn = end[1] - start[1]
    if gaps is None:
        turn = mod_pi(turn)
        return turn if turn <= math.pi - turn else turn - math.pi
    return turn


def rotation(blocked: Sequence[Interval], start: float, end: float) -> float | None:
    """The signed turn [rad] of the shorter free arc from heading start to heading end, in place; None
    if both arcs are blocked. Headings repeat after pi."""
    gaps = free_gaps(blocked)
    return turn_between(gaps, locate(gaps, start), locate(gaps, end))


def sweep_clear(points: Sequence[Point], box: Box, theta: float, dx: float, dy: float) -> bool:
    """True if the box at heading theta, translated from the origin to (dx, dy), touches none of the
    points: point q is inside the swept hexagon iff some t in [0, 1] puts q - t*(dx, dy) inside the box."""
    c, s = math.cos(theta), math.sin(theta)
    ex, ey = c * dx + s * dy, -s * dx + c * dy  # the segment in the box's frame
    a, b = box.a, box.b
    for x, y in points:
        qx, qy = c * x + s * y, -s * x + c * y
        lo, hi = 0.0, 1.0
        for q, e, half in ((qx, ex, a), (qy, ey, b)):
            if e == 0.0:
                if abs(q) > half:
                    lo, hi = 1.0, 0.0
                    break
                continue
            t1, t2 = (q - half) / e, (q + half) / e
            if t1 > t2:
                t1, t2 = t2, t1
            lo, hi = max(lo, t1), min(hi, t2)
            if lo > hi:
                break
        if lo <= hi:
            return False
    return True


@dataclass(frozen=True)
class Place:
    """What one robot's scan says about the object centred on that robot, in the robot's frame."""

    points: tuple[Point, ...]
    blocked: tuple[Interval, ...]
    gaps: Gaps
    fitting: tuple[int, ...]  # the heading bins at which the box fits
    bins: tuple[Where, ...]  # each bin located among the gaps

    @property
    def turns_freely(self) -> bool:
        """No heading blocked: the object can turn all round here."""
        return not self.blocked


def place(points: tuple[Point, ...], box: Box) -> Place:
    blocked = blocked_headings(points, box)
    gaps = free_gaps(blocked)
    bins = tuple(locate(gaps, h) for h in HEADINGS)
    return Place(points, blocked, gaps, tuple(k for k in range(BINS) if bins[k] is not None), bins)


def swept_class(p: Place) -> SafetyClass:
    """U if no heading fits, S if the object turns all round, SM otherwise."""
    if not p.fitting:
        return SafetyClass.U
    return SafetyClass.S if p.turns_freely else SafetyClass.SM


def swept_theta_d(p: Place, obstacle_bearing: float) -> float | None:
    """For an SM place: the fitting bin's heading [rad] nearest the paper's theta_d (along the nearest
    wall), so a display shows the heading the plan can hold nearest the paper's; None elsewhere."""
    if swept_class(p) is not SafetyClass.SM:
        return None
    wall = paper_theta_d(obstacle_bearing)
    return min((HEADINGS[k] for k in p.fitting), key=lambda h: (delta(h, wall), h))


class Move(NamedTuple):
    """An admissible move (u, h) -> (v, h'): its cost and how it goes."""

    cost: float
    option: str  # "A": turn at u, then translate; "B": translate, then turn at v
    turn: float  # [rad] signed rotation in place (counter-clockwise positive), |turn| is charged
    heading: float  # [rad] the translation's heading, in u's frame


Moves = tuple[tuple[Move | None, ...], ...]  # [h][h'] for every bin pair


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
    v from h - phi to h'. A move is admitted if either is; its cost is c*F*d + tau*|turn| of the one
    that turns less (A on a tie), with c = alpha unless the object can turn all round at v.
    """
    d = 1.0 if params.metric is Metric.HOPS else math.hypot(dx, dy)
    c = 1.0 if v.turns_freely else params.alpha
    translation = c * params.force * d
    # Only points near the segment can meet a swept box: the rest is skipped for all 24 headings.
    reach = math.hypot(box.a, box.b)
    near = [q for q in (*u.points, *v_points) if _segment_distance(q, dx, dy) <= reach]
    # Where each turn starts or ends among the free gaps, and which translations are clear, once per
    # edge: a None or False rules a whole column (option A, by h') or row (option B, by h) out.
    at_u = [mod_pi(h2 + phi) for h2 in HEADINGS]  # h' in u's frame
    ends_at_u = [
        locate(u.gaps, at_u[h2])
        if v.bins[h2] is not None and sweep_clear(near, box, at_u[h2], dx, dy)
        else None
        for h2 in range(BINS)
    ]  # option A: turn at u into h', translate at it
    starts_at_v = [
        locate(v.gaps, HEADINGS[h] - phi)
        if u.bins[h] is not None and sweep_clear(near, box, HEADINGS[h], dx, dy)
        else None
        for h in range(BINS)
    ]  # option B: translate at h, turn at v from it
    torque = params.torque
    table: list[tuple[Move | None, ...]] = []
    for h in range(BINS):
        row: list[Move | None] = [None] * BINS
        start_u, start_v = u.bins[h], starts_at_v[h]
        if start_u is not None:
            for h2 in v.fitting:
                best: Move | None = None
                turn = turn_between(u.gaps, start_u, ends_at_u[h2])
                if turn is not None:
                    best = Move(translation + torque * abs(turn), "A", turn, at_u[h2])
                turn = turn_between(v.gaps, start_v, v.bins[h2])
                if turn is not None and (best is None or abs(turn) < abs(best.turn)):
                    best = Move(translation + torque * abs(turn), "B", turn, HEADINGS[h])
                row[h2] = best
        table.append(tuple(row))
    return tuple(table)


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
    option say how it turns and where. theta is given mod pi, in [0, pi)."""
    (x0, y0), (x1, y1) = start, end
    turns = max(1, math.ceil(abs(move.turn) / max_turn))
    steps = max(1, math.ceil(math.hypot(x1 - x0, y1 - y0) / max_step))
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
