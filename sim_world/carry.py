"""The carried object along a planned path, on ground truth: its poses, and whether it hits anything.

A planner's path becomes object poses (x [m], y [m], theta [rad]) in the global frame, theta the
object's long-axis angle, at most MAX_STEP apart and at most MAX_TURN apart in angle, and every pose's
footprint (the length x width box centred on the pose) is checked against the true obstacles
(obstacles, closed doors, the arena's edge) with shapely.

Keyframes are poses with theta kept unwrapped, so that a pair also says which way the object turns:
between two the object moves linearly in x, y and theta together, and a pair with equal x, y is a
rotation in place (keyframes_to_poses).

Each cost model lays its path out as keyframes or poses its own way (its Truth's carry, in its module
of sim_world/reference/: the paper's headings in paper.py).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import numpy.typing as npt
import shapely
from shapely.geometry import Polygon
from shapely.geometry.base import BaseGeometry

from agent.core.types import ObjectSpec
from sim_world.scenario import Scenario
from sim_world.world import World

Floats = npt.NDArray[np.float64]

MAX_STEP = 0.02  # [m] between consecutive poses
MAX_TURN = 0.035  # [rad] between consecutive poses
_DIGITS = 6  # poses in result.json to the micrometre and microradian
# Cut a little finer than the bounds so that rounding to _DIGITS cannot push a step over them.
CUT_STEP = MAX_STEP - 2 * 10.0**-_DIGITS
CUT_TURN = MAX_TURN - 2 * 10.0**-_DIGITS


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
        np.ceil(np.maximum(np.hypot(d[:, 0], d[:, 1]) / CUT_STEP, np.abs(d[:, 2]) / CUT_TURN)), 1
    ).astype(np.int64)
    n[np.all(d == 0.0, axis=1)] = 0  # a repeated keyframe adds nothing
    seg = np.repeat(np.arange(len(d)), n)
    # fraction of its segment that each pose has covered: 1/n, 2/n, ... 1
    frac = (np.arange(len(seg)) - np.repeat(np.cumsum(n) - n, n) + 1) / np.repeat(n, n)
    return np.concatenate([k[:1], k[seg] + frac[:, None] * d[seg]])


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
        clear = np.minimum(clear, distances(shapely.polygons(corners), obstacle))
    return np.asarray(clear, dtype=float)


def distances(shapes: npt.NDArray[np.object_], obstacle: BaseGeometry) -> Floats:
    """shapely.distance(shapes, obstacle), the same floats: the distance to a geometry of many parts is
    the least to any one part, which GEOS measures one by one; here an STRtree of the parts picks the
    nearest for each shape (a tenth of the time for a path's thousands of footprints among a large
    world's hundreds of obstacles)."""
    out = np.full(len(shapes), np.inf)
    parts = shapely.get_parts(obstacle)
    if len(shapes) and len(parts):
        (at, _), d = shapely.STRtree(parts).query_nearest(shapes, return_distance=True, all_matches=False)
        out[at] = d
    return out


def collides(
    poses: npt.ArrayLike, obj: ObjectSpec, obstacle: BaseGeometry, bounds: tuple[float, float, float, float]
) -> npt.NDArray[np.bool_]:
    """clearances(...) <= 0 without the distances: a corner on or past the arena's edge, or the
    footprint meeting the obstacle (GEOS's distance is 0 exactly where the two intersect). The
    pictures ask it of every carried pose, twice a run."""
    corners = footprints(poses, obj)
    if len(corners) == 0:
        return np.zeros(0, dtype=bool)
    xmin, ymin, xmax, ymax = bounds
    x, y = corners[..., 0], corners[..., 1]
    hit = ((x <= xmin) | (x >= xmax) | (y <= ymin) | (y >= ymax)).any(axis=1)
    if not obstacle.is_empty:
        shapely.prepare(obstacle)
        hit |= shapely.intersects(shapely.polygons(corners), obstacle)
    return np.asarray(hit, dtype=bool)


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
