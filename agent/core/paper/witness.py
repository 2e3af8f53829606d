"""A neighbour's class and theta_d, witnessed by this robot's own readings.

A robot's class (its distance to the nearest obstacle, d_min) and its theta_d (the direction of that
obstacle) are its own say, but its neighbours sense the same walls. What this robot u senses bounds
what a neighbour v can truthfully claim:

- *upper*: every obstacle point u senses is one for v too, so v's d_min is at most v's distance to it.
  The points are u's nearest one (an exact reading) and, with a range scan, every beam that hit
  (its reading is off by at most SCAN_NOISE_SIGMAS sigma along the beam, so that much is added).
- *lower*: nothing lies within u's own d_min of u, so nothing lies within d_min(u) - |uv| of v.
- *theta_d*: an SM robot's nearest obstacle point lies at its d_min, somewhere in [lower, upper] and
  in [MinDim/2, MaxDim/2), along the normal of its theta_d, one way or the other. If all four ends of
  those two segments fall inside u's own obstacle-free disk, no obstacle point can be there: the
  claimed theta_d is refuted. (The disk is convex, so a segment is inside when both ends are.)

A claim of S needs d_min >= MaxDim/2 and one of SM MinDim/2 <= d_min < MaxDim/2 (classify); a class or
theta_d these bounds rule out is refuted, and the receiver takes no route through it (its edge does not
exist), as if the neighbour were U. An honest claim is never refuted: every bound is a true bound of
the claimant's real d_min and nearest point, and the slack covers the float rounding of working them
out in another frame. Only the receiver's own readings are used: nothing a liar says can make an honest
neighbour look refuted.

What it cannot witness: a claim consistent with every bound (the points this robot sees may be far from
the claimant, its free disk too small to hold both ends of a wrong normal), nor anything where the
readings are not exact (an infinite d_min, a real sensor's error beyond the scan's stated noise).
docs/security.md, "Class and theta_d witnessed", says what bound on a liar's gain that leaves.

Pure, and without numpy (a robot alone loads none): the scalar node uses `seen`, `refutes` and
`refutes_theta`; the batch core works `seen` out per edge with the same functions (the same floats, bit
for bit), compares as `refutes` does in columns, and calls `refutes_theta` for the edges whose claimant
sits inside the receiver's free disk (`could_refute_theta`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

from agent.core.types import SCAN_NOISE_SIGMAS, NeighborObs, ObjectSpec, SafetyClass, SensorReading

# relative to the distances involved, plus an absolute micrometre: far above float rounding, far below
# any clearance that matters
SLACK_RELATIVE, SLACK_ABSOLUTE = 1e-9, 1e-6

_S, _SM = SafetyClass.S, SafetyClass.SM
_cos, _sin, _hypot, _INF = math.cos, math.sin, math.hypot, math.inf


class Seen(NamedTuple):
    """What this robot's readings say of one neighbour, in this robot's frame."""

    x: float  # [m] the neighbour's place
    y: float  # [m]
    upper: float  # [m] its d_min is at most this (inf: nothing known)
    lower: float  # [m] and at least this (-inf: nothing known)
    free: float  # [m] radius of this robot's own obstacle-free disk less the slack (-inf: unknown)


_new = tuple.__new__  # a NamedTuple built without its keyword-handling __new__ (several times faster)
# (x, y, how far [m] the true obstacle point may be from it, its distance [m] from this robot)
Point = tuple[float, float, float, float]


def hits(reading: SensorReading) -> tuple[Point, ...]:
    """The obstacle points of a reading: its nearest one, and every scan beam that hit something."""
    out: list[Point] = []
    d = reading.obstacle_range
    if math.isfinite(d):
        out.append((d * math.cos(reading.obstacle_bearing), d * math.sin(reading.obstacle_bearing), 0.0, d))
    scan, reach = reading.scan, reading.scan_range
    if scan:
        margin = SCAN_NOISE_SIGMAS * reading.scan_noise
        step = 2.0 * math.pi / len(scan)
        for k, r in enumerate(scan):
            if r < reach:  # a beam that read its maximum range saw nothing (or its noise reached it)
                a = step * k
                out.append((r * math.cos(a), r * math.sin(a), margin, r))
    return tuple(out)


def seen(reading: SensorReading, nb: NeighborObs, points: tuple[Point, ...], reach: float = math.inf) -> Seen:
    """Neighbour nb as `reading` (whose `hits` are `points`) bounds it. A point more than `reach` [m]
    farther from us than nb is skipped: it bounds nb's d_min only above reach (the node passes
    MaxDim/2, above which no bound refutes anything)."""
    # once per link and reading, for every robot of a batch (tens of thousands): local names, and the
    # common reading without a scan (one point) without the loop
    rng, bearing, hypot = nb.range, nb.bearing, _hypot
    x, y = rng * _cos(bearing), rng * _sin(bearing)
    if len(points) == 1:
        px, py, margin, _ = points[0]
        upper = hypot(px - x, py - y) + margin
    else:
        upper = _INF
        for px, py, margin, r in points:
            if r - rng > reach:  # |p - nb| >= |p| - |nb| > reach
                continue
            u = hypot(px - x, py - y) + margin
            if u < upper:  # noqa: PLR1730 - cheaper than min() in this loop
                upper = u
    if upper < _INF:
        upper += SLACK_RELATIVE * (upper + rng) + SLACK_ABSOLUTE
    d = reading.obstacle_range
    if not d < _INF:  # inf or NaN: nothing known of our free space
        return _new(Seen, (x, y, upper, -_INF, -_INF))
    slack = SLACK_RELATIVE * (d + rng) + SLACK_ABSOLUTE
    return _new(Seen, (x, y, upper, d - rng - slack, d - slack))


def refutes(claimed: SafetyClass, w: Seen, obj: ObjectSpec) -> bool:
    """Does a neighbour's d_min within [w.lower, w.upper] rule out its claimed class?"""
    if claimed is _S:
        return w.upper < obj.max_dim / 2.0
    if claimed is _SM:
        return w.upper < obj.min_dim / 2.0 or w.lower >= obj.max_dim / 2.0
    return False  # a claim of U offers no edge: refuting it would buy nothing


def could_refute_theta(w: Seen) -> bool:
    """False where refutes_theta is False whatever the theta: the claimant is not inside our free disk
    (the midpoint of two ends of a segment through it would be). The batch core's filter."""
    return w.free > 0.0 and w.x * w.x + w.y * w.y < w.free * w.free


def refutes_theta(theta: float, w: Seen, obj: ObjectSpec) -> bool:
    """Does our free disk rule out an SM neighbour's theta_d (turned into our frame [rad])? Call only for
    a claim of SM that `refutes` lets pass."""
    if not could_refute_theta(w):
        return False
    near = max(obj.min_dim / 2.0, w.lower)  # [m] where along the normal its nearest point can be
    far = min(obj.max_dim / 2.0, w.upper)
    if near > far:
        return False  # readings that disagree (none do): say nothing
    nx, ny = math.sin(theta), -math.cos(theta)  # the normal: theta_d - pi/2
    free = w.free
    for t in (near, -near, far, -far):
        if math.hypot(w.x + t * nx, w.y + t * ny) >= free:
            return False
    return True
