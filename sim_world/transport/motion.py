"""One leg of the carried object's motion: from a pose to the next robot's place, turning before,
after or while it translates (options A, B, C, as a move of the models over (robot, heading) goes), and the poses
along it.

Progress along a leg is measured as effort [m]: the translation's length plus, for a turn, the arc
that the object's corner sweeps (|turn| * half the diagonal). A speed in m per round is then the
farthest any point of the box moves in a round, turning in place included.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agent.core.types import ObjectSpec
from sim_world.carry import CUT_STEP, CUT_TURN, Floats

Pose = tuple[float, float, float]  # x [m], y [m], theta [rad] (unwrapped: the sign of a turn counts)

OPTIONS = ("A", "B", "C")  # turn first, turn last, turn while translating


def corner(obj: ObjectSpec) -> float:
    """[m] half the box's diagonal: how far a corner moves per radian turned about the centre."""
    return math.hypot(obj.length, obj.width) / 2


@dataclass(frozen=True)
class Leg:
    """From `start` to robot `to`'s place (x, y), turning by `turn` [rad, signed] as `option` says."""

    start: Pose
    to: int
    x: float  # [m]
    y: float  # [m]
    turn: float  # [rad] counter-clockwise positive
    option: str

    def __post_init__(self) -> None:
        if self.option not in OPTIONS:
            raise ValueError(f"a leg's option is one of {OPTIONS}, not {self.option!r}")

    def span(self) -> float:
        """[m] the translation's length."""
        return math.hypot(self.x - self.start[0], self.y - self.start[1])

    def effort(self, obj: ObjectSpec) -> float:
        """[m] the leg's whole length as progress counts it (translation plus the corner's arc)."""
        if self.option == "C":
            return max(self.span(), abs(self.turn) * corner(obj))
        return self.span() + abs(self.turn) * corner(obj)

    def end(self) -> Pose:
        return (self.x, self.y, self.start[2] + self.turn)

    def pose_at(self, s: float, obj: ObjectSpec) -> Pose:
        """The pose after progress s [m] (clipped to the leg)."""
        x0, y0, t0 = self.start
        total = self.effort(obj)
        if total <= 0.0 or s >= total:
            return self.end()
        s = min(max(s, 0.0), total)
        spin = abs(self.turn) * corner(obj)
        if self.option == "C":
            f = s / total
            return (x0 + f * (self.x - x0), y0 + f * (self.y - y0), t0 + f * self.turn)
        span = self.span()
        if self.option == "A":
            turned = min(s, spin)
            moved = s - turned
        else:
            moved = min(s, span)
            turned = s - moved
        f = moved / span if span > 0.0 else 1.0
        g = turned / spin if spin > 0.0 else 1.0
        return (x0 + f * (self.x - x0), y0 + f * (self.y - y0), t0 + g * self.turn)

    def poses(self, s0: float, s1: float, obj: ObjectSpec) -> Floats:
        """Poses from progress s0 to s1, both included, consecutive ones at most CUT_STEP [m] and
        CUT_TURN [rad] apart (those of sim_world/carry.py: the carry check's sampling)."""
        ds = min(CUT_STEP, CUT_TURN * corner(obj))
        n = max(1, math.ceil((s1 - s0) / ds))
        return np.array([self.pose_at(s0 + (s1 - s0) * k / n, obj) for k in range(n + 1)], dtype=float)
