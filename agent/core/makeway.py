"""Making way for the carried object (issue 28), sans-IO: what a robot plans on while the object is near,
and where it goes when the object's coming sweep covers its place. Both are pure functions of the
robot's own reading (its own frame; the ObjectNotice in it says where the object is and which poses it
will take within the next rounds).

- plan_reading: the reading the planner uses. A robot tells the object's returns from the rest (it
  knows the object's footprint from the notice), or its tree would route the object around itself:
  its nearest obstacle and hidden beams are those without the object. Line of sight stays as sensed:
  the object does block the links through it.
- where_to: a place the robot senses free, away from the coming sweep, or None (stay). A candidate
  (rings about the robot, nearest first) must lie at least MARGIN from every rectangle of the sweep,
  from every obstacle the robot senses along the way there (within what the two beams either side of
  its bearing saw, less their noise; without a scan, within the disc d_min says is free) and, at 2 * MARGIN, from every neighbour; the way there must not
  cross the object where it is now.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import numpy.typing as npt

from agent.core.types import SCAN_NOISE_SIGMAS, ObjectNotice, SensorReading

Floats = npt.NDArray[np.float64]

MARGIN = 0.02  # [m] kept from the sweep, from sensed obstacles, and half of it from other robots
RINGS = 24  # candidate rings about the robot, evenly out to its reach
ANGLES = 32  # candidates per ring


def plan_reading(reading: SensorReading) -> SensorReading:
    """The reading without the object's returns (the reading itself where no object is near)."""
    n = reading.carried
    if n is None:
        return reading
    scan = reading.scan
    if n.hidden:
        beams = list(scan)
        for k, r in n.hidden:
            beams[k] = r
        scan = tuple(beams)
    return replace(
        reading, obstacle_range=n.clear_range, obstacle_bearing=n.clear_bearing, scan=scan, carried=None
    )


def _poses(n: ObjectNotice) -> Floats:
    return np.array([n.pose, *n.sweep], dtype=float).reshape(-1, 3)


def in_sweep(n: ObjectNotice, xy: Floats, margin: float = MARGIN) -> npt.NDArray[np.bool_]:
    """For points xy (rows, own frame [m]): within `margin` of the object's rectangle now or at any pose
    of its sweep (each rectangle grown by margin on every side)."""
    poses = _poses(n)
    dx = xy[:, None, 0] - poses[None, :, 0]
    dy = xy[:, None, 1] - poses[None, :, 1]
    c, s = np.cos(poses[:, 2])[None, :], np.sin(poses[:, 2])[None, :]
    along, across = dx * c + dy * s, -dx * s + dy * c
    inside = (np.abs(along) < n.length / 2 + margin) & (np.abs(across) < n.width / 2 + margin)
    out: npt.NDArray[np.bool_] = np.asarray(inside.any(axis=1), dtype=bool)
    return out


def must_move(reading: SensorReading, margin: float = MARGIN) -> bool:
    """The object's coming sweep covers this robot's place (or comes within margin of it)."""
    n = reading.carried
    return n is not None and bool(in_sweep(n, np.zeros((1, 2)), margin)[0])


def _seg_point_dist(p: Floats, q: Floats) -> Floats:
    """Distances (candidates x points) from the segments origin-p[i] to the points q[j]."""
    pp = (p**2).sum(axis=1)[:, None]
    t = np.clip((p @ q.T) / np.where(pp > 0, pp, 1.0), 0.0, 1.0)
    return np.hypot(q[None, :, 0] - t * p[:, None, 0], q[None, :, 1] - t * p[:, None, 1])


def _crosses_box(p: Floats, pose: tuple[float, float, float], hl: float, hw: float) -> npt.NDArray[np.bool_]:
    """Whether each segment origin-p[i] meets the rectangle (centre, heading, half sizes): a slab test in
    the rectangle's frame."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    ox, oy = -pose[0], -pose[1]
    a0, b0 = ox * c + oy * s, -ox * s + oy * c  # the origin in the box's frame
    da = p[:, 0] * c + p[:, 1] * s
    db = -p[:, 0] * s + p[:, 1] * c
    lo, hi = np.zeros(len(p)), np.ones(len(p))
    for o, d, h in ((a0, da, hl), (b0, db, hw)):
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # a tiny d: t is ±inf, as meant
            t1, t2 = (-h - o) / d, (h - o) / d
        flat = d == 0.0
        t_lo = np.where(flat, np.where(abs(o) <= h, -np.inf, np.inf), np.minimum(t1, t2))
        t_hi = np.where(flat, np.where(abs(o) <= h, np.inf, -np.inf), np.maximum(t1, t2))
        lo, hi = np.maximum(lo, t_lo), np.minimum(hi, t_hi)
    out: npt.NDArray[np.bool_] = lo <= hi
    return out


def candidates(reach: float) -> Floats:
    """The places tried [m, own frame], nearest first: RINGS rings out to reach, ANGLES on each."""
    radii = reach * np.arange(1, RINGS + 1) / RINGS
    angles = 2.0 * math.pi * np.arange(ANGLES) / ANGLES
    r, a = np.meshgrid(radii, angles, indexing="ij")
    return np.stack([(r * np.cos(a)).ravel(), (r * np.sin(a)).ravel()], axis=1)


def where_to(reading: SensorReading, margin: float = MARGIN) -> tuple[float, float] | None:
    """Where (x, y [m], own frame) this robot goes to make way, or None: the sweep does not cover it, or
    it senses no free place (it stays)."""
    n = reading.carried
    if n is None or not must_move(reading, margin):
        return None
    env = plan_reading(reading)
    if env.scan:
        beams = len(env.scan)
        r = np.asarray(env.scan, dtype=float)
        step = 2.0 * math.pi / beams
        bearing = step * np.arange(beams)
        hit = r < env.scan_range
        points = np.stack([r[hit] * np.cos(bearing[hit]), r[hit] * np.sin(bearing[hit])], axis=1)
        reach = env.scan_range
        p = candidates(reach)
        # free as far as the two beams either side of its bearing saw, less their noise and the margin
        k = np.floor(np.mod(np.arctan2(p[:, 1], p[:, 0]), 2.0 * math.pi) / step).astype(int) % beams
        seen = np.minimum(r[k], r[(k + 1) % beams]) * math.cos(step / 2)
        ok = np.hypot(p[:, 0], p[:, 1]) <= seen - margin - SCAN_NOISE_SIGMAS * env.scan_noise
    else:
        points = np.empty((0, 2))
        reach = env.obstacle_range - margin
        if reach <= 0.0:
            return None
        p = candidates(reach)
        ok = np.ones(len(p), dtype=bool)
    ok &= ~in_sweep(n, p, margin)
    hl, hw = n.length / 2 + margin, n.width / 2 + margin
    if not in_sweep(n._replace(sweep=()), np.zeros((1, 2)), margin)[0]:  # a robot under it leaves through it
        ok &= ~_crosses_box(p, n.pose, hl, hw)
    if len(points):
        ok &= (_seg_point_dist(p, points) >= margin).all(axis=1)
    others = np.array([(o.range * math.cos(o.bearing), o.range * math.sin(o.bearing)) for o in env.neighbors])
    if len(others):
        d = np.hypot(p[:, None, 0] - others[None, :, 0], p[:, None, 1] - others[None, :, 1])
        ok &= (d >= 2.0 * margin).all(axis=1)
    free = np.flatnonzero(ok)
    if not len(free):
        return None
    x, y = p[free[0]]
    return float(x), float(y)
