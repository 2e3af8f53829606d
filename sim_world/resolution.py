"""Whether the robots' range scans resolve the world well enough for a plan that rests on them.

A model that plans from the scans' points (the registry's scan_resolution says which) admits a
move only when the object, inflated by a margin m = r + 3 sigma on every side, misses every point the
two robots' scans saw; r is the resolution its margin assumes, and the world truncates a beam's noise
at 3 sigma. That keeps the object off the obstacles on ground truth only where the scans resolve them
to r, and this module checks that they do, on the world's ground truth:

  *Resolved*: for every robot e and every obstacle or arena-edge point y within RHO of e, some beam of
  e that hits reliably (true range below R - 3 sigma, so that its noise never turns it into a miss)
  hits within r of the cone K(e, y) = conv(disk(e, MinDim / 2), y).

Why that suffices. A move's straight translation sweeps a convex region that holds the object at
both robots, and its turns in place sweep regions star-shaped about the turning robot, each pose
holding the disk of radius MinDim / 2 about it; every point x of them lies within RHO = comm_range / 2
+ MaxDim / 2 of a robot e about which the region is star-shaped (the nearer end of the translation, or
the turning robot). If x were inside an obstacle, the first obstacle point y on the segment from e to
x is within RHO, and K(e, y) lies in the region; the resolved beam's point is within r of it, its
sensed point within m, so the inflated object along the move holds a sensed point and the move was
refused. A screw (the object turning while it translates) is checked at samples (screw_clear) and is
not covered by this argument; tests/test_resolution.py carries every tree move of random worlds on
ground truth, screws included.

The check samples the outlines at most SPACING * r apart and asks each sample to be covered within r
less half that spacing, so that every point between two samples is covered within r. What the
beams cannot resolve is a sharp tip or a thin wall seen end-on between two beams; each refusal names
the robot, the place and by how much its beams miss it.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import shapely
from scipy.spatial import cKDTree
from shapely.geometry.base import BaseGeometry

from agent.core.models import plan_model
from agent.core.types import SCAN_NOISE_SIGMAS
from sim_world.world import World

Floats = npt.NDArray[np.float64]

SPACING = 0.1  # boundary samples at most this fraction of the resolution apart


@dataclass(frozen=True)
class Unresolved:
    """One robot near which the world has a feature its scan cannot resolve."""

    robot: int
    where: tuple[float, float]  # [m] global: the boundary point covered worst
    miss: float  # [m] how far the nearest reliable beam point is from covering it, beyond the resolution

    def line(self) -> str:
        x, y = self.where
        by = (
            "no beam of it hits near there"
            if math.isinf(self.miss)
            else f"its beams miss it by {self.miss * 1000:.1f} mm"
        )
        return f"robot {self.robot}'s scan does not resolve the obstacle at ({x:.3f}, {y:.3f}): {by} beyond the resolution"


def reach(world: World) -> float:
    """[m] RHO: how far from a robot a point of one of its moves can be (module docstring)."""
    return world.scenario.comm_range / 2.0 + world.scenario.obj.max_dim / 2.0


def boundary_samples(
    obstacle: BaseGeometry, bounds: tuple[float, float, float, float], step: float
) -> Floats:
    """Points (rows x, y) [m] along the obstacles' outlines and the arena's edge, at most `step` apart
    along every edge, every vertex among them."""
    xmin, ymin, xmax, ymax = bounds
    rings = [np.array([(xmin, ymin), (xmax, ymin), (xmax, ymax), (xmin, ymax), (xmin, ymin)], dtype=float)]
    for line in shapely.get_parts(shapely.boundary(obstacle)) if not obstacle.is_empty else []:
        for part in shapely.get_parts(line):
            rings.append(np.asarray(shapely.get_coordinates(part), dtype=float))
    out = []
    for ring in rings:
        a, b = ring[:-1], ring[1:]
        n = np.maximum(np.ceil(np.hypot(*(b - a).T) / step), 1).astype(np.int64)
        seg = np.repeat(np.arange(len(a)), n)
        frac = (np.arange(len(seg)) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n, n)
        out.append(a[seg] + frac[:, None] * (b - a)[seg])
        out.append(ring[-1:])
    return np.concatenate(out) if out else np.empty((0, 2))


def _cone_distances(p: Floats, y: Floats, b: float) -> Floats:
    """[m] distance from each point p (rows) to each cone K(y) = conv(disk(0, b) and y), for y (rows):
    shape (y, p). K is the disk, with the triangle of y and the disk's two tangent points from y."""
    big = np.hypot(y[:, 0], y[:, 1])[:, None]  # L
    length = np.where(big > b, big, 1.0)
    ux, uy = y[:, 0:1] / length, y[:, 1:2] / length
    px = p[None, :, 0] * ux + p[None, :, 1] * uy
    py = np.abs(-p[None, :, 0] * uy + p[None, :, 1] * ux)  # the cone is symmetric about its axis
    c = np.minimum(b / length, 1.0)
    tx, ty = b * c, b * np.sqrt(1.0 - c * c)  # the upper tangent point
    ex, ey = big - tx, -ty  # the side, from the tangent point to the apex (L, 0)
    t = np.clip(((px - tx) * ex + (py - ty) * ey) / np.maximum(ex * ex + ey * ey, 1e-300), 0.0, 1.0)
    side = np.hypot(px - tx - t * ex, py - ty - t * ey)
    inside = (px >= tx) & (ex * (py - ty) - ey * (px - tx) <= 0.0) & (big > b)
    disk = np.maximum(np.hypot(p[None, :, 0], p[None, :, 1]) - b, 0.0)
    return np.asarray(np.where(inside, 0.0, np.where(big > b, np.minimum(disk, side), disk)))


def _resolution(world: World) -> float | None:
    """[m] the resolution the world's cost model plans its scans with; None: it plans from none."""
    scan, scn = world.scan, world.scenario
    return (
        None
        if scan is None
        else plan_model(scn.cost.model).scan_resolution(scan.beams, scan.max_range, scn.obj)
    )


def unresolved(world: World) -> list[Unresolved]:
    """The robots whose scans do not resolve the world around them (empty: every one does), for the
    world's present obstacles and door states."""
    scan, r = world.scan, _resolution(world)
    if scan is None or r is None:
        return []
    step = SPACING * r if r > 0.0 else 1e-3  # a model that trusts its scan fully is refused near any wall
    need = r - step / 2.0
    reliable = scan.max_range - SCAN_NOISE_SIGMAS * scan.noise
    samples = boundary_samples(world.obstacle_geometry(), world.bounds, step)
    tree = cKDTree(samples)
    poses = world.poses()
    scans = world.true_scans()
    angles = 2.0 * math.pi * np.arange(scan.beams) / scan.beams
    rho = reach(world)
    body = world.scenario.obj.min_dim / 2.0
    out = []
    for i in world.robot_ids():
        x, y, th = poses[i]
        near = tree.query_ball_point((x, y), rho)
        if not near:
            continue
        ranges = np.asarray(scans[i], dtype=float)
        ok = ranges < reliable
        if not ok.any():
            miss = np.full(len(near), np.inf)
        else:
            beam = np.stack([np.cos(angles[ok] + th), np.sin(angles[ok] + th)], axis=1) * ranges[ok, None]
            rel = samples[near] - (x, y)
            miss = _cone_distances(beam, rel, body).min(axis=1) - need
        worst = int(np.argmax(miss))
        if miss[worst] > 0.0:
            wx, wy = samples[near][worst]
            out.append(Unresolved(i, (float(wx), float(wy)), float(miss[worst])))
    return out


ALLOW_FLAG = "--allow-unresolvable"


def scenario_unresolved(world: World) -> list[Unresolved]:
    """unresolved() for the world as it starts and after each of its scenario's events in turn (doors,
    robots added and removed), on a copy: the world given is left as it is."""
    scn = world.scenario
    if _resolution(world) is None:
        return []
    copy = World(scn)
    found = {u.robot: u for u in unresolved(copy)}
    for event in scn.events:
        event.apply(copy)
        for u in unresolved(copy):
            found.setdefault(u.robot, u)
    return sorted(found.values(), key=lambda u: -u.miss)


def refusal(world: World) -> str | None:
    """One line that refuses a world whose scans do not resolve it (None: they do)."""
    bad = scenario_unresolved(world)
    if not bad:
        return None
    more = f" (and {len(bad) - 1} more robots)" if len(bad) > 1 else ""
    return (
        f"the {world.scenario.cost.model} model plans from the range scans, and here they cannot vouch for"
        f" its moves: {bad[0].line()}{more}; give the scan more beams (sensing.scan.beams, now"
        f" {world.scan.beams if world.scan else 0}) or pass {ALLOW_FLAG} to plan without that guarantee"
    )


def refused(world: World, allow: bool, prog: str) -> bool:
    """Say on stderr, as program `prog`, that the world is refused (True: stop, exit 2), or with
    `allow` warn of it in one line and go on (False); nothing when the scans resolve it."""
    line = refusal(world)
    if line is not None:
        print(f"{prog}: error: {line}" if not allow else f"{prog}: WARNING: {line}", file=sys.stderr)
    return line is not None and not allow
