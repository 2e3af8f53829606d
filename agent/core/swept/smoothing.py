"""Smoothing a swept path by its own robots, from their readings: corners cut where the scans allow.

The swept tree moves the object from robot to robot, so its path bends at every robot's position even
where the space around is open. Every robot on the path can straighten its own corner: it sees the
path robots before and after it (line-of-sight neighbours in its reading), it hears their beams
(SweptMessage.scan), and so it can run on a shorter line the very tests a planned move passes
(agent/core/swept/moves.py: the rectangle's swept box free of the scan points, rotations in place only
along a free arc of headings).

The path is kept as stops: positions where the object may turn in place, joined by translations at
a fixed heading (or by a planned screw, option C, turning while it translates: left as planned, as
are the corners at its ends). A cut at a stop V between its neighbours P and N replaces P -> V -> N by
P -> a -> b -> N, with a and b the points a fraction t of the way from V toward P and toward N
(t = 1 drops the stop: a shortcut from P straight to N); the turn V made moves to a (then the object
translates a -> b at the new heading) or to b (it translates at the old heading, then turns), and is
admitted if a -> b is clear and the turn free where it happens, against the points of the path
robots that the replaced stretch passed by (from the one before P's robot to the one after N's), and
if the box stays within one of those robots' scan range all along a -> b (a cut must not cross what
no robot looked at). Cuts are tried t = 1 first (the farthest), then shorter,
pass after pass along the path until no cut is admitted.

P -> a and b -> N lie on legs already admitted at the same headings, and one segment is shorter than
the two it replaces, so the smoothed path is never longer than the planned one. Everything is in the
start robot's frame, chained along the path from each robot's reading of the next (the relative poses
a token passed along the path would gather); nothing here touches ground truth: sim_world turns the
keyframes into poses and checks them.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import NamedTuple

from agent.core.geometry import mod_pi
from agent.core.swept.moves import Move, neighbour_moves
from agent.core.swept.place import (
    Box,
    Place,
    Point,
    blocked_headings,
    moved_points,
    neighbour_pose,
    place,
    reading_box,
    rotation,
    scan_points,
    sweep_clear,
    wire_scan,
)
from agent.core.types import Mission, SensorReading

State = tuple[int, int]  # (robot id, heading bin)
Keyframe = tuple[float, float, float]  # x [m], y [m], theta [rad] unwrapped, in the start robot's frame

CUTS = (1.0, 0.75, 0.5, 0.25, 0.125, 0.0625)  # fractions t of the two legs a cut takes, farthest first
MIN_LEG = 0.01  # [m] a cut leaves no leg shorter than this
MIN_GAIN = 1e-6  # [m] a cut that saves less is not made
MAX_PASSES = 50  # along the path; each pass either shortens it or ends the smoothing
COVER_STEP = 0.05  # [m] between the box centres at which a cut's coverage by the scans is checked


class Smoothed(NamedTuple):
    """A smoothed path: the object's keyframes, start to goal, and the lengths before and after."""

    # Between consecutive keyframes the object moves linearly in x, y and theta together: a
    # translation (same theta), a turn in place (same x, y) or a planned screw (both change).
    keyframes: tuple[Keyframe, ...]
    length: float  # [m] translation along the smoothed path
    planned: float  # [m] translation along the planned one


@dataclass
class _Stop:
    """A position where the object may turn: the headings it holds there, in order (unwrapped)."""

    x: float  # [m]
    y: float  # [m]
    headings: list[float]  # [rad] [0] arriving, [-1] leaving; a turn in place between consecutive ones
    owner: int  # index of the path robot whose scan vouches for it
    screw: bool = False  # the object reaches it turning while it translates (option C): left as it is


def _place(reading: SensorReading, box: Box, scan_range: float) -> Place:
    """A robot's place from its beams as its messages carry them (wire_scan), read with scan_range
    (all robots scan alike, so a receiver reads a sender's beams with its own range)."""
    return place(scan_points(wire_scan(reading.scan), scan_range), box)


def _planned_move(
    u: SensorReading, v_id: int, v: SensorReading, h: int, h2: int, mission: Mission
) -> tuple[Move, tuple[float, float, float]] | None:
    """The move from u's bin h to bin h2 of its neighbour v_id (whose reading is v), as u judges it
    from its reading and v's beams, and v's pose (dx [m], dy [m], phi [rad]) in u's frame; None if v
    is not u's neighbour or no admissible move joins the two bins."""
    nb = next((n for n in u.neighbors if n.id == v_id), None)
    if nb is None:
        return None
    box = reading_box(u, mission.obj)
    move = neighbour_moves(_place(u, box, u.scan_range), _place(v, box, u.scan_range), nb, box, mission.cost)[
        h
    ][h2]
    return None if move is None else (move, neighbour_pose(nb))


def _compose(pose: tuple[float, float, float], rel: tuple[float, float, float]) -> tuple[float, float, float]:
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    return (x + c * rel[0] - s * rel[1], y + s * rel[0] + c * rel[1], th + rel[2])


def _planned_stops(
    states: Sequence[State], readings: Mapping[int, SensorReading], mission: Mission
) -> tuple[list[_Stop], list[tuple[Point, ...]], list[Point], Box]:
    """The plan as stops in the start robot's frame, each path robot's points and position in that
    frame, and the box the start robot inflates."""
    first = readings[states[0][0]]
    box = reading_box(first, mission.obj)
    poses = [(0.0, 0.0, 0.0)]
    found: list[Move] = []
    for (u, h), (v, h2) in itertools.pairwise(states):
        step = _planned_move(readings[u], v, readings[v], h, h2, mission)
        if step is None:
            raise ValueError(f"no admissible move from {(u, h)} to {(v, h2)} in these readings")
        found.append(step[0])
        poses.append(_compose(poses[-1], step[1]))
    points = [
        moved_points(_place(readings[u], box, first.scan_range).points, *pose)
        for (u, _), pose in zip(states, poses, strict=True)
    ]
    u0, h0 = states[0]
    theta = _place(readings[u0], box, first.scan_range).headings[h0]
    stops = [_Stop(0.0, 0.0, [theta], 0)]
    for k, m in enumerate(found):
        x, y, _ = poses[k + 1]
        if m.option == "A":
            stops[-1].headings.append(theta + m.turn)
            stops.append(_Stop(x, y, [theta + m.turn], k + 1))
        elif m.option == "B":
            stops.append(_Stop(x, y, [theta, theta + m.turn], k + 1))
        else:
            stops.append(_Stop(x, y, [theta + m.turn], k + 1, screw=True))
        theta += m.turn
    return stops, points, [(x, y) for x, y, _ in poses], box


def _turn_free(
    points: Sequence[Point], box: Box, x: float, y: float, start: float, end: float
) -> float | None:
    """The signed turn [rad] in place at (x, y) from heading start to one equal to end mod pi, along a
    free arc, None if there is none; 0.0 when the two are the same heading."""
    d = mod_pi(end - start)
    if min(d, math.pi - d) <= 1e-12:
        return 0.0
    return rotation(blocked_headings([(px - x, py - y) for px, py in points], box), start, end)


def _clear(points: Sequence[Point], box: Box, theta: float, a: Point, b: Point) -> bool:
    return sweep_clear([(px - a[0], py - a[1]) for px, py in points], box, theta, b[0] - a[0], b[1] - a[1])


@dataclass(frozen=True)
class _Seen:
    """What the robots that vouch for a cut saw: their points, and where they are."""

    points: tuple[Point, ...]
    centres: tuple[Point, ...]
    reach: float  # [m] how far from a centre the box's centre may be for its scan to cover the box

    def covers(self, a: Point, b: Point) -> bool:
        """Every box centre along a -> b lies within reach of some robot, so the box is in its range."""
        n = max(1, math.ceil(math.hypot(b[0] - a[0], b[1] - a[1]) / COVER_STEP))
        return all(
            any(
                math.hypot(a[0] + (b[0] - a[0]) * i / n - cx, a[1] + (b[1] - a[1]) * i / n - cy) <= self.reach
                for cx, cy in self.centres
            )
            for i in range(n + 1)
        )


def _cut(stops: list[_Stop], k: int, seen: _Seen, box: Box) -> bool:
    """Cut the corner at stops[k] if some fraction in CUTS is admitted; True if it was."""
    points = seen.points
    prev, stop, nxt = stops[k - 1], stops[k], stops[k + 1]
    if stop.screw or nxt.screw:
        return False  # a screw is admitted where neither end lets the box turn: no cut can move it
    vx, vy = stop.x, stop.y
    t_in, t_out = stop.headings[0], stop.headings[-1]
    d_prev = math.hypot(prev.x - vx, prev.y - vy)
    d_next = math.hypot(nxt.x - vx, nxt.y - vy)
    for t in CUTS:
        if t < 1.0 and min(d_prev, d_next) * t < MIN_LEG:
            continue
        a = (vx + t * (prev.x - vx), vy + t * (prev.y - vy))
        b = (vx + t * (nxt.x - vx), vy + t * (nxt.y - vy))
        if t * (d_prev + d_next) - math.hypot(b[0] - a[0], b[1] - a[1]) < MIN_GAIN:
            return False  # a straight corner: no fraction gains anything
        if not seen.covers(a, b):
            continue
        turn = _turn_free(points, box, *a, t_in, t_out)  # option A: turn at a, then translate
        at_a = turn is not None and _clear(points, box, t_in + turn, a, b)
        if not at_a:
            turn = _turn_free(points, box, *b, t_in, t_out)  # option B: translate, then turn at b
            if turn is None or not _clear(points, box, t_in, a, b):
                continue
        assert turn is not None
        shift = t_in + turn - t_out  # a multiple of pi: the same footprint, kept unwrapped downstream
        for later in stops[k + 1 :]:
            later.headings = [h + shift for h in later.headings]
        t_new = t_in + turn
        if t == 1.0:
            if at_a:
                prev.headings.append(t_new)
            else:
                nxt.headings.insert(0, t_in)
            del stops[k]
        else:
            ahead = [t_in, t_new] if at_a else [t_in]
            behind = [t_new] if at_a else [t_in, t_new]
            stops[k : k + 1] = [_Stop(*a, ahead, stop.owner), _Stop(*b, behind, stop.owner)]
        return True
    return False


def _length(stops: Sequence[_Stop]) -> float:
    return sum(math.hypot(b.x - a.x, b.y - a.y) for a, b in itertools.pairwise(stops))


def smooth(states: Sequence[State], readings: Mapping[int, SensorReading], mission: Mission) -> Smoothed:
    """The smoothed path of `states` ((robot, bin), start to goal, consecutive robots neighbours),
    readings holding every path robot's reading. Raises ValueError if a planned move is not
    admissible in these readings (the states are not a path they plan)."""
    if not states:
        return Smoothed((), 0.0, 0.0)
    stops, points, centres, box = _planned_stops(states, readings, mission)
    planned = _length(stops)
    reach = readings[states[0][0]].scan_range - math.hypot(box.a, box.b)

    def seen(k: int) -> _Seen:
        # The robots along the planned path from the one before the cut's first stop's owner to the
        # one after its last stop's: what the path the cut replaces passed by.
        owners = [s.owner for s in stops[k - 1 : k + 2]]
        lo, hi = max(0, min(owners) - 1), min(len(points), max(owners) + 2)
        return _Seen(tuple(p for q in points[lo:hi] for p in q), tuple(centres[lo:hi]), reach)

    for _ in range(MAX_PASSES):
        changed = False
        k = 1
        while k < len(stops) - 1:
            if _cut(stops, k, seen(k), box):
                changed = True
            k += 1
        if not changed:
            break
    keyframes = [(s.x, s.y, h) for s in stops for h in s.headings]
    kept = tuple(f for i, f in enumerate(keyframes) if i == 0 or f != keyframes[i - 1])
    return Smoothed(kept, _length(stops), planned)
