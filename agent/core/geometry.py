"""Angle helpers shared by the core and the world: every angle in radians."""

from __future__ import annotations

import math

TWO_PI = 2.0 * math.pi


def wrap_angle(a: float) -> float:
    """a mapped into [-pi, pi)."""
    return (a + math.pi) % TWO_PI - math.pi


def mod_pi(a: float) -> float:
    """a mapped into [0, pi): an undirected orientation, since theta_d and theta_d + pi are one footprint."""
    r = a % math.pi
    return 0.0 if r >= math.pi else r  # float rounding can land exactly on pi


def delta(a: float, b: float) -> float:
    """Rotation between two object orientations, modulo pi (reading note 3), in [0, pi/2]."""
    d = abs(a - b) % math.pi
    return min(d, math.pi - d)
