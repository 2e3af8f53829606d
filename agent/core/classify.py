"""Configuration space of one robot's location (paper 3.1, docs/reading-notes.md notes 1-3)."""

from __future__ import annotations

import math

from agent.core.geometry import mod_pi
from agent.core.types import ObjectSpec, SafetyClass


def classify(d_min: float, obj: ObjectSpec) -> SafetyClass:
    """S, SM or U from the distance to the nearest obstacle d_min [m], with the object centred here."""
    if d_min >= obj.max_dim / 2.0:
        return SafetyClass.S  # the whole rotating footprint fits
    if d_min >= obj.min_dim / 2.0:
        return SafetyClass.SM  # fits when the long side lies along the wall
    return SafetyClass.U


def gamma(d_min: float, obj: ObjectSpec) -> float:
    """Safety factor, eq. (1): >= 1 in S and SM."""
    return d_min / (obj.min_dim / 2.0)


def theta_d(obstacle_bearing: float) -> float:
    """Desired object orientation [rad, in [0, pi)] in the robot's frame.

    The normal of the nearest obstacle points along the bearing to its nearest point (for an edge and
    for a vertex alike); the object's x-axis is laid orthogonal to it, i.e. parallel to the wall.
    """
    return mod_pi(obstacle_bearing + math.pi / 2.0)
