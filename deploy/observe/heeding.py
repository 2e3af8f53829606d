"""Time for the robots to make way over Zenoh (docs/transport.md, "In memory and over Zenoh"): pure,
the clock given as an argument.

In memory a robot told of the coming sweep in a round has moved by the next. Over Zenoh the notice
goes to the world, the world pushes the robot its reading, the robot asks to move and the world's
move comes back to the carrier: under load that takes longer than a look of the monitor, and an
object that took its rounds as fast as the looks came went over robots that were on their way out.
So the object goes over a robot's place only once that robot was told of it there at least `grace`
seconds before (or after `max_hold` seconds of holding, when the robot is counted in `overlaps` as
in memory: it found no place to go, or never heard).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np
import numpy.typing as npt

from agent.core.types import ObjectSpec

Floats = npt.NDArray[np.float64]
Pose = tuple[float, float, float]

GRACE = 0.5  # [s] from the notice to the object going over a robot's place
MAX_HOLD = 5.0  # [s] the object holds at most this long for the robots ahead, then goes on


def covered(poses: Floats, places: Mapping[int, Pose], obj: ObjectSpec, margin: float) -> set[int]:
    """The robots whose place lies within `margin` [m] of the object's rectangle at any of the poses
    (rows x, y, theta, world frame), strictly inside with margin 0: a robot's own rule in its frame
    (agent/core/makeway.py in_sweep) and the count of overlaps (sim_world/transport/carried.py)."""
    if not len(places) or not len(poses):
        return set()
    ids = list(places)
    xy = np.array([places[i][:2] for i in ids], dtype=float)
    d = xy[:, None, :] - poses[None, :, :2]
    c, s = np.cos(poses[:, 2])[None, :], np.sin(poses[:, 2])[None, :]
    along, across = d[..., 0] * c + d[..., 1] * s, -d[..., 0] * s + d[..., 1] * c
    inside = (np.abs(along) < obj.length / 2 + margin) & (np.abs(across) < obj.width / 2 + margin)
    return {ids[k] for k in np.flatnonzero(inside.any(axis=1)).tolist()}


class Heeding:
    """When each robot was told of the object at its place, and whether the object may go on."""

    def __init__(self, grace: float = GRACE, max_hold: float = MAX_HOLD) -> None:
        self.grace = grace
        self.max_hold = max_hold
        self.told: dict[int, tuple[Pose, float]] = {}  # robot -> (its place, when it was told there)
        self._since: float | None = None  # when the object began to hold

    def tell(self, rids: Iterable[int], places: Mapping[int, Pose], now: float) -> None:
        """These robots, at their places, are in the sweep the world is told now (the others are not)."""
        told = {}
        for r in rids:
            kept = self.told.get(r)
            told[r] = kept if kept is not None and kept[0] == places[r] else (places[r], now)
        self.told = told

    def waiting_for(self, rids: Iterable[int], places: Mapping[int, Pose], now: float) -> list[int]:
        """Of the robots the coming rounds go over, those not told at their place `grace` ago."""
        out = []
        for r in rids:
            kept = self.told.get(r)
            if kept is None or kept[0] != places[r] or now - kept[1] < self.grace:
                out.append(r)
        return sorted(out)

    def holds(self, rids: Iterable[int], places: Mapping[int, Pose], now: float) -> bool:
        """Does the object wait this look for the robots it would go over?"""
        if not self.waiting_for(rids, places, now):
            self._since = None
            return False
        if self._since is None:
            self._since = now
        if now - self._since < self.max_hold:
            return True
        self._since = None  # held long enough: it goes on, and holds again for the robots after
        return False
