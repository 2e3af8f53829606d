"""One round of the transport, sans-IO: the object's state, what the world is on ground truth, and a
guide (the robot at the object's place and what it reports, guidance.py) go in; the next state comes out.

The object follows legs (motion.py): a leg ends at a robot's place, and there the object asks that
robot (the robot nearest its centre, the one it reached on a tie) for the next leg. Before it moves it
samples its rectangle along the round's part of the leg on ground truth (sim_world/carry.py
clearances, the carry check's sampling); a part that touches anything is not taken. The object then
waits where it is: if the robot it left has since chosen another way (the tree re-formed after a
door closed), it goes back to that robot along the poses it came by and takes the new way from there;
if the swarm has settled and still says nothing new, it stops, and says why.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from enum import Enum

import numpy as np
import numpy.typing as npt
import shapely
from shapely.geometry.base import BaseGeometry

from agent.core.types import ObjectSpec
from sim_world.carry import Floats, clearances
from sim_world.transport.motion import Leg, Pose

EPS = 1e-9  # [m] progress this close to a leg's end is its end
MAX_LEGS = 64  # legs begun in one round at most: robots at one place cannot make a round spin


class Status(Enum):
    MOVING = "moving"
    WAITING = "waiting"  # held: no route, or the way ahead touches an obstacle (for now)
    ARRIVED = "arrived"
    STOPPED = "stopped"


@dataclass(frozen=True)
class Halt:
    """A guide's answer where there is no leg to take: why, and whether the object is at the goal."""

    reason: str
    arrived: bool = False


Guide = Callable[[int, Pose], "Leg | Halt"]  # robot at the object's place, the object's pose -> a leg


@dataclass(frozen=True)
class Ground:
    """The world on ground truth, as the stepper checks against it: the object, the obstacles (closed
    doors included), the arena and the robots' places (global frame)."""

    obj: ObjectSpec
    obstacle: BaseGeometry
    bounds: tuple[float, float, float, float]
    ids: tuple[int, ...]
    xy: Floats  # (n, 2) [m], row k robot ids[k]

    def __post_init__(self) -> None:
        if not self.obstacle.is_empty:
            shapely.prepare(self.obstacle)

    def nearest(self, x: float, y: float) -> int:
        """The robot nearest (x, y), the lowest id on a tie."""
        d = np.hypot(self.xy[:, 0] - x, self.xy[:, 1] - y)
        return self.ids[int(np.argmin(d))]

    def place(self, rid: int) -> tuple[float, float] | None:
        try:
            k = self.ids.index(rid)
        except ValueError:
            return None
        return float(self.xy[k, 0]), float(self.xy[k, 1])


def no_route(rid: int) -> Halt:
    return Halt(f"robot {rid} has no route to the goal")


def ground_of(
    obj: ObjectSpec,
    obstacle: BaseGeometry,
    bounds: tuple[float, float, float, float],
    places: dict[int, tuple[float, float, float]] | dict[int, tuple[float, float]],
) -> Ground:
    ids = tuple(sorted(places))
    xy = np.array([places[i][:2] for i in ids], dtype=float).reshape(-1, 2)
    return Ground(obj, obstacle, bounds, ids, xy)


@dataclass(frozen=True)
class Carried:
    """The transport's state after a round."""

    pose: Pose
    leg: Leg | None = None
    done: float = 0.0  # [m] progress along leg (motion.py's effort)
    status: Status = Status.MOVING
    reason: str = ""
    travelled: float = 0.0  # [m] the centre's path so far
    min_clearance: float = math.inf  # [m] over every pose sampled and taken, on ground truth
    back: bool = False  # the leg goes back to the robot it began at (the tree changed its mind)
    at: int | None = None  # the robot whose place the leg began at (it may have made way since)


def reverse(leg: Leg, pose: Pose, frm: int) -> Leg:
    """The leg from `pose` (on `leg`) back to its start along the same poses: a turn taken first is
    undone last, and the other way round."""
    option = {"A": "B", "B": "A", "C": "C"}[leg.option]
    return Leg(pose, frm, leg.start[0], leg.start[1], leg.start[2] - pose[2], option)


def _path_length(poses: Floats) -> float:
    return float(np.hypot(np.diff(poses[:, 0]), np.diff(poses[:, 1])).sum()) if len(poses) > 1 else 0.0


def step(
    state: Carried, guide: Guide, ground: Ground, speed: float, *, settled: bool
) -> tuple[Carried, Floats]:
    """The object's state after one round at `speed` [m per round], and the poses it went through
    (sampled as the check sampled them, first the pose it was at). `settled`: the swarm's tree has
    not changed for a while, so a guide's silence or a blocked way is final."""
    if state.status in (Status.ARRIVED, Status.STOPPED):
        return state, np.array([state.pose], dtype=float)
    obj = ground.obj
    budget = speed
    taken: list[Floats] = [np.array([state.pose], dtype=float)]
    s = replace(state, status=Status.MOVING, reason="")
    for _ in range(MAX_LEGS):
        if budget <= EPS:
            break
        if s.leg is None or s.done >= s.leg.effort(obj) - EPS:
            s = _next_leg(s, guide, ground, settled)
            if s.leg is None:
                break
        leg = s.leg
        assert leg is not None
        if not s.back:
            # the robot this leg began at may have chosen another way since (the tree re-formed)
            turned = _rethought(s, guide, ground)
            if turned is not None and turned.leg is not None:
                s, leg = turned, turned.leg
        total = leg.effort(obj)
        s1 = min(s.done + budget, total)
        poses = leg.poses(s.done, s1, obj)
        clear = clearances(poses, obj, ground.obstacle, ground.bounds)
        if len(clear) and float(clear.min()) <= 0.0:
            hit = poses[int(np.argmax(clear <= 0.0))]
            at = f"({hit[0]:.3f}, {hit[1]:.3f}, {math.degrees(hit[2]) % 180:.1f} deg)"
            if clear[0] <= 0.0:  # the world changed around it (a door closed onto it)
                why = f"the object touches an obstacle where it stands, at {at}"
            elif s.back:
                why = f"the way back to robot {leg.to} would touch an obstacle at {at}"
            else:
                why = (
                    f"the move from robot {_frm(s, ground)} to robot {leg.to} would touch an obstacle at {at}"
                )
            s = replace(s, status=Status.STOPPED if settled else Status.WAITING, reason=why)
            break
        taken.append(poses[1:])
        budget -= s1 - s.done
        s = replace(
            s,
            pose=(float(poses[-1, 0]), float(poses[-1, 1]), float(poses[-1, 2])),
            done=s1,
            travelled=s.travelled + _path_length(poses),
            min_clearance=min(s.min_clearance, float(clear.min())) if len(clear) else s.min_clearance,
        )
    return s, np.concatenate(taken)


def _frm(s: Carried, ground: Ground) -> int:
    """The robot the current leg began at (the one it asked), else the one nearest the leg's start."""
    if s.at is not None and ground.place(s.at) is not None:
        return s.at
    assert s.leg is not None
    return ground.nearest(s.leg.start[0], s.leg.start[1])


def _next_leg(s: Carried, guide: Guide, ground: Ground, settled: bool) -> Carried:
    """At a leg's end (or the start): the leg the robot at the object's place gives, or why none."""
    if s.leg is not None and ground.place(s.leg.to) is not None:
        at = s.leg.to
    elif s.leg is None and s.at is not None and ground.place(s.at) is not None:
        at = s.at  # set down at a robot's place (Carrying.begin)
    else:
        at = ground.nearest(s.pose[0], s.pose[1])
    answer = guide(at, s.pose)
    if isinstance(answer, Halt):
        status = Status.ARRIVED if answer.arrived else Status.STOPPED if settled else Status.WAITING
        return replace(s, leg=None, done=0.0, status=status, reason=answer.reason, back=False, at=at)
    return replace(s, leg=answer, done=0.0, back=False, at=at)


def _rethought(s: Carried, guide: Guide, ground: Ground) -> Carried | None:
    """The way back, if the robot the current leg began at now gives another leg from its place."""
    leg = s.leg
    if leg is None or s.done <= EPS:
        return None
    frm = _frm(s, ground)
    answer = guide(frm, leg.start)
    if isinstance(answer, Leg) and (answer.to, answer.option, answer.turn) == (leg.to, leg.option, leg.turn):
        return None
    return replace(s, leg=reverse(leg, s.pose, frm), done=0.0, back=True)


def path_length(poses: npt.ArrayLike) -> float:
    """[m] the length of the centre's path through poses (rows x, y, theta)."""
    return _path_length(np.asarray(poses, dtype=float).reshape(-1, 3))


def run_legs(
    start: Pose, guide: Guide, ground: Ground, speed: float, *, max_rounds: int
) -> tuple[Carried, list[Pose], Sequence[Floats]]:
    """Round after round on a world that does not change, until the object arrives or stops: the
    final state, the pose after each round and each round's sampled poses."""
    s = Carried(start)
    per_round: list[Pose] = [start]
    sampled: list[Floats] = []
    for _ in range(max_rounds):
        s, poses = step(s, guide, ground, speed, settled=True)
        per_round.append(s.pose)
        sampled.append(poses)
        if s.status in (Status.ARRIVED, Status.STOPPED):
            break
    return s, per_round, sampled
