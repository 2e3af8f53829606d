"""The carried object as the world's sensing sees it (issue 28, docs/transport.md "Robots make way").

While a transport runs, the object's rectangle is one more part of O for what the robots sense
(obstacle distances, scans, line of sight: World.sense_all), never for ground truth
(World.obstacle_geometry, which the object's own checks use). Every robot near the object's coming
sweep also gets an ObjectNotice in its own frame: the object's pose, the poses it will take within the
next rounds, and its own sensing with the object's returns told apart (the nearest point of O without
the object, the beams the object hides and what lies behind them), as a robot that knows the object's
footprint in its frame separates them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from shapely.geometry import Polygon

from agent.core.types import ObjectNotice, ObjectSpec

Floats = npt.NDArray[np.float64]
Pose = tuple[float, float, float]
HIDDEN_EPS = 1e-12  # [m] a beam that reads less than this below its range without the object is not hidden


@dataclass(frozen=True)
class CarriedObject:
    """The object as the world holds it: its pose and coming sweep (global frame), `rounds` ahead."""

    obj: ObjectSpec
    pose: Pose
    sweep: tuple[Pose, ...]
    rounds: int

    def footprint(self) -> Polygon:
        return rectangle(self.pose, self.obj)

    def reach(self) -> float:
        """[m] half the object's diagonal."""
        return math.hypot(self.obj.length, self.obj.width) / 2


def rectangle(pose: Pose, obj: ObjectSpec) -> Polygon:
    x, y, t = pose
    c, s = math.cos(t), math.sin(t)
    hl, hw = obj.length / 2, obj.width / 2
    return Polygon(
        [(x + c * a - s * b, y + s * a + c * b) for a, b in ((hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw))]
    )


def near(carried: CarriedObject, xy: Floats, comm_range: float) -> npt.NDArray[np.bool_]:
    """The robots (rows of xy [m]) that hear of the object: within comm_range of its footprint at any
    pose it is at or will take within its rounds (a disc about each pose's centre)."""
    centres = np.array([carried.pose, *carried.sweep], dtype=float)[:, :2]
    d = np.hypot(xy[:, None, 0] - centres[None, :, 0], xy[:, None, 1] - centres[None, :, 1]).min(axis=1)
    out: npt.NDArray[np.bool_] = d <= comm_range + carried.reach()
    return out


def in_frame(pose: Pose, robot: Pose) -> Pose:
    """A global pose in the robot's own frame (heading unwrapped as given minus the robot's)."""
    x, y, t = robot
    c, s = math.cos(t), math.sin(t)
    dx, dy = pose[0] - x, pose[1] - y
    return (c * dx + s * dy, -s * dx + c * dy, pose[2] - t)


def notice(
    carried: CarriedObject,
    robot: Pose,
    clear: tuple[float, float],
    seen_scan: tuple[float, ...],
    clear_scan: tuple[float, ...],
) -> ObjectNotice:
    """The robot's ObjectNotice: clear is its (d_min, bearing) without the object, the scans its beams
    with and without it (empty without a scan)."""
    hidden = tuple(
        (k, b) for k, (a, b) in enumerate(zip(seen_scan, clear_scan, strict=True)) if a < b - HIDDEN_EPS
    )
    return ObjectNotice(
        length=carried.obj.length,
        width=carried.obj.width,
        pose=in_frame(carried.pose, robot),
        sweep=tuple(in_frame(p, robot) for p in carried.sweep),
        rounds=carried.rounds,
        clear_range=clear[0],
        clear_bearing=clear[1],
        hidden=hidden,
    )
