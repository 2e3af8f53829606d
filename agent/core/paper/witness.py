"""A neighbour's class, witnessed by this robot's own reading.

A robot's class is its own say (its distance to the nearest obstacle, d_min), but its neighbours sense
the same walls. The obstacle point this robot senses nearest (at obstacle_range along obstacle_bearing,
an exact reading) is an obstacle point for its neighbour v too, so v's d_min is at most v's distance to
it: the *bound*. A claim of S needs d_min >= MaxDim/2 and one of SM d_min >= MinDim/2 (classify); a
claim the bound rules out is refuted, and the receiver takes no route through it (its edge does not
exist), as if the neighbour were U. An honest claim is never refuted: the bound is a true upper bound
of the claimant's d_min, and SLACK covers the float rounding of working it out in another frame.

What it cannot witness: a claim consistent with the bound (the point this robot sees may be far from
the claimant), and theta_d (the nearest point alone says nothing of the wall's direction at v).
docs/security.md, "Class witnessed", says what bound on a liar's gain that leaves.

Pure, and without numpy (a robot alone loads none): the scalar node uses `bound` and `refutes`; the
batch core works `bound` out per edge with the same function (the same float, bit for bit) and
compares as `refutes` does, in columns.
"""

from __future__ import annotations

import math

from agent.core.types import NeighborObs, ObjectSpec, SafetyClass, SensorReading

# relative to the distances involved, plus an absolute micrometre: far above float rounding, far below
# any clearance that matters
SLACK_RELATIVE, SLACK_ABSOLUTE = 1e-9, 1e-6


def bound(reading: SensorReading, nb: NeighborObs) -> float:
    """An upper bound [m] of neighbour nb's d_min: its distance to our nearest obstacle point."""
    d = reading.obstacle_range
    if not math.isfinite(d):
        return math.inf
    dx = d * math.cos(reading.obstacle_bearing) - nb.range * math.cos(nb.bearing)
    dy = d * math.sin(reading.obstacle_bearing) - nb.range * math.sin(nb.bearing)
    return math.hypot(dx, dy) + SLACK_RELATIVE * (d + nb.range) + SLACK_ABSOLUTE


def refutes(claimed: SafetyClass, upper: float, obj: ObjectSpec) -> bool:
    """Does a neighbour's d_min of at most `upper` rule out its claimed class?"""
    if claimed is SafetyClass.S:
        return upper < obj.max_dim / 2.0
    if claimed is SafetyClass.SM:
        return upper < obj.min_dim / 2.0
    return False
