"""The carried object along a planned path, on ground truth: its poses, and whether it hits anything.

The planner's path is a list of robots (the paper model) or of (robot, heading bin) states (the swept
model). Either becomes object poses (x [m], y [m], theta [rad]) in the global frame, theta the
object's long-axis angle, at most MAX_STEP apart and at most MAX_TURN apart in angle, and every pose's
footprint (the length x width box centred on the pose) is checked against the true obstacles
(obstacles, closed doors, the arena's edge) with shapely.

Keyframes are poses with theta kept unwrapped, so that a pair also says which way the object turns:
between two the object moves linearly in x, y and theta together, and a pair with equal x, y is a
rotation in place (keyframes_to_poses).

Paper model (section 3.3): the object starts at the start robot with its long axis along the bearing
to the next hop; arriving at an SM robot it has turned to theta_d or theta_d + pi, whichever is nearer;
arriving at an S robot it keeps its heading. Along each link the heading turns linearly with the
distance travelled, since the paper says where the object must be aligned but not when it turns.
Classes and theta_d come from the world's ground truth (the same rule as the robots', reading notes 1-3).

Swept model: bin k of robot i is the global heading place.headings[k] + robot i's heading (each robot
has its own bins, agent/core/swept/moves.py heading_bins); each move goes as agent/core/swept/moves.py move_motion lays it out (option A turns in place at
the robot it leaves, then translates; B translates, then turns at the robot it reaches), the turn the
plan chose, the longer way round where only that arc is free.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt
import shapely
from shapely.geometry import Polygon
from shapely.geometry.base import BaseGeometry

from agent.core.classify import classify, theta_d
from agent.core.swept.moves import Move, move_motion
from agent.core.types import ObjectSpec, SafetyClass
from sim_world.scenario import Scenario
from sim_world.swept_reference import State, SweptReference
from sim_world.swept_reference import plan as swept_plan
from sim_world.world import World

Floats = npt.NDArray[np.float64]

MAX_STEP = 0.02  # [m] between consecutive poses
MAX_TURN = 0.035  # [rad] between consecutive poses
_DIGITS = 6  # poses in result.json to the micrometre and microradian
# Cut a little finer than the bounds so that rounding to _DIGITS cannot push a step over them.
_STEP = MAX_STEP - 2 * 10.0**-_DIGITS
_TURN = MAX_TURN - 2 * 10.0**-_DIGITS


def turn(a: float, b: float) -> float:
    """The signed rotation [rad] in [-pi/2, pi/2) that takes long-axis angle a onto b or b + pi."""
    return (b - a + math.pi / 2) % math.pi - math.pi / 2


def keyframes_to_poses(keys: npt.ArrayLike) -> Floats:
    """Poses (rows x, y, theta) from keyframes (rows x, y, unwrapped theta): each keyframe is a pose,
    and between two the object moves linearly in steps at most MAX_STEP [m] and MAX_TURN [rad]."""
    k = np.asarray(keys, dtype=float).reshape(-1, 3)
    if len(k) == 0:
        return np.empty((0, 3))
    d = np.diff(k, axis=0)
    n = np.maximum(
        np.ceil(np.maximum(np.hypot(d[:, 0], d[:, 1]) / _STEP, np.abs(d[:, 2]) / _TURN)), 1
    ).astype(np.int64)
    n[np.all(d == 0.0, axis=1)] = 0  # a repeated keyframe adds nothing
    seg = np.repeat(np.arange(len(d)), n)
    # fraction of its segment that each pose has covered: 1/n, 2/n, ... 1
    frac = (np.arange(len(seg)) - np.repeat(np.cumsum(n) - n, n) + 1) / np.repeat(n, n)
    return np.concatenate([k[:1], k[seg] + frac[:, None] * d[seg]])


def paper_keyframes(world: World, path: Sequence[int]) -> Floats:
    """Keyframes of the paper model's motion along `path` (robot ids, start to goal): one per robot."""
    if not path:
        return np.empty((0, 3))
    obj = world.scenario.obj
    poses = world.poses()
    xy = np.array([poses[i][:2] for i in path], dtype=float)
    if len(path) > 1:
        heading = math.atan2(xy[1, 1] - xy[0, 1], xy[1, 0] - xy[0, 0])
    else:  # the start is the goal: no next hop to face, only its own class
        heading = _aligned(world, path[0], obj) or 0.0
    thetas = [heading]
    for rid in path[1:]:
        want = _aligned(world, rid, obj)
        if want is not None:
            heading += turn(heading, want)
        thetas.append(heading)
    return np.column_stack([xy, thetas])


def _aligned(world: World, rid: int, obj: ObjectSpec) -> float | None:
    """theta_d [rad, global] of an SM robot on ground truth; None where the object need not align."""
    d_min, (qx, qy) = world.nearest_obstacle(rid)
    if classify(d_min, obj) is not SafetyClass.SM:
        return None
    x, y, _ = world.pose(rid)
    return theta_d(math.atan2(qy - y, qx - x))


def footprints(poses: npt.ArrayLike, obj: ObjectSpec) -> Floats:
    """The object's corners at each pose, shape (n, 4, 2) [m], counter-clockwise."""
    p = np.asarray(poses, dtype=float).reshape(-1, 3)
    half = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=float) * (obj.length / 2, obj.width / 2)
    c, s = np.cos(p[:, 2])[:, None], np.sin(p[:, 2])[:, None]
    x = p[:, 0:1] + c * half[:, 0] - s * half[:, 1]
    y = p[:, 1:2] + s * half[:, 0] + c * half[:, 1]
    return np.stack([x, y], axis=2)


def obstacles(scenario: Scenario, door_closed: Mapping[str, bool]) -> BaseGeometry:
    """O for a door state (a door missing from door_closed keeps the scenario's state): the same
    geometry as World.obstacle_geometry, for a reader that has a result and its scenario only."""
    parts = [Polygon(p) for p in scenario.obstacles] + [
        Polygon(d.polygon) for d in scenario.doors if door_closed.get(d.name, d.closed)
    ]
    return shapely.union_all(parts) if parts else shapely.GeometryCollection()


def clearances(
    poses: npt.ArrayLike, obj: ObjectSpec, obstacle: BaseGeometry, bounds: tuple[float, float, float, float]
) -> Floats:
    """Per pose, the distance [m] from the object's footprint to the nearest obstacle or the arena's
    edge; 0 where it touches or overlaps one (touching counts as a collision, as it blocks sight)."""
    corners = footprints(poses, obj)
    if len(corners) == 0:
        return np.empty(0)
    xmin, ymin, xmax, ymax = bounds
    # A convex box inside the arena is nearest to the edge at one of its corners.
    wall = np.min(
        np.stack(
            [corners[..., 0] - xmin, xmax - corners[..., 0], corners[..., 1] - ymin, ymax - corners[..., 1]]
        ),
        axis=(0, 2),
    )
    clear = wall.clip(min=0.0)
    if not obstacle.is_empty:
        shapely.prepare(obstacle)
        clear = np.minimum(clear, shapely.distance(shapely.polygons(corners), obstacle))
    return np.asarray(clear, dtype=float)


def carry_block(poses: Floats, obj: ObjectSpec, world: World) -> dict[str, Any]:
    """result.json's "carry" (docs/result-format.md) for the poses of one path: theta shown in
    [0, pi), clearances against the world's obstacles now."""
    clear = clearances(poses, obj, world.obstacle_geometry(), world.bounds)
    shown = np.round(poses, _DIGITS)
    shown[:, 2] = np.round(np.mod(poses[:, 2], math.pi), _DIGITS)
    shown[shown[:, 2] >= round(math.pi, _DIGITS), 2] = 0.0  # rounding up to pi is the angle 0
    return {
        "poses": shown.tolist(),
        "collision_free": bool(np.all(clear > 0.0)),
        "min_clearance": float(clear.min()) if len(clear) else None,
    }


def paper_carry(world: World, path: Sequence[int]) -> dict[str, Any]:
    """The carry block of the paper model's path (robot ids, start to goal; empty: no path)."""
    return carry_block(keyframes_to_poses(paper_keyframes(world, path)), world.scenario.obj, world)


def swept_poses(
    world: World,
    states: Sequence[State],
    move: Callable[[State, State], Move | None],
    heading: Callable[[State], float],
) -> Floats:
    """Poses of the swept model's motion along `states` ((robot, heading bin), start to goal), each move
    as move(a, b) says it goes (option A or B, its signed turn), heading(s) being state s's global
    heading [rad] (its robot's place.headings of the bin plus the robot's heading: SweptReference.heading)."""
    poses = world.poses()
    if not states:
        return np.empty((0, 3))
    out: list[tuple[float, float, float]] = [(*poses[states[0][0]][:2], heading(states[0]))]
    for a, b in itertools.pairwise(states):
        m = move(a, b)
        if m is None:
            raise ValueError(f"no admissible move from {a} to {b}")
        ua, ub = poses[a[0]], poses[b[0]]
        out += move_motion(ua[:2], ub[:2], m, heading(a), max_step=_STEP, max_turn=_TURN)[1:]
    return np.array(out, dtype=float)


def swept_reference_carry(world: World) -> tuple[SweptReference, list[State], dict[str, Any]]:
    """The swept reference on the world's ground truth (noise-free scans), its path from the
    scenario's start and that path's carry block."""
    scn = world.scenario
    ref = swept_plan(world, scn.obj, scn.cost, scn.goal)
    path = ref.path(scn.start) if scn.start in ref.robots else []
    return ref, path, carry_block(swept_poses(world, path, ref.move, ref.heading), scn.obj, world)
