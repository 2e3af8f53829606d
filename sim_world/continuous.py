"""A continuous-space reference for psi: the shortest collision-free path of a disk through the arena.

The robots' own psi (reading note 7) compares the planned path with the shortest path over the same
robots, so it says nothing about how well the swarm samples the space. This reference does not depend
on the robots at all: the object, reduced to the disk of radius rho = MinDim/2 that it needs at least
(an SM location is one where that disk fits, reading note 1), moves from the start robot's position to
the goal robot's through the free configuration space

    F = { p : d_min(p) >= rho } = (bounds shrunk by rho) minus (obstacles and closed doors grown by rho)

and its shortest path in F is a polyline whose interior vertices lie on the boundary of F where F is
locally non-convex. Growing a polygon by a disk rounds its corners into arcs; shapely approximates each
quarter-circle by `quad_segs` chords whose vertices lie on the arc, so the computed length is shorter
than the true one by at most a factor 1 - sinc(pi / (4 quad_segs)) on the arc part (3e-4 for 16).

The search is a reduced visibility graph: nodes are the start, the goal and the reflex vertices of F's
boundary; an edge joins two nodes whose segment lies in F and is tangent to the boundary at each
reflex end (a shortest path never turns at a vertex it could cut). Dijkstra gives the length.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import shapely
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from shapely.geometry import Point, Polygon, box
from shapely.geometry.base import BaseGeometry
from shapely.geometry.polygon import orient

from sim_world.scenario import Scenario

QUAD_SEGS = 16  # chords per quarter circle of a grown corner
_COVER_TOL = 1e-9  # [m] a boundary-hugging segment may stray this far outside F by rounding

Points = npt.NDArray[np.float64]  # rows of x, y [m]


@dataclass(frozen=True)
class ContinuousPath:
    length: float  # [m]
    points: tuple[tuple[float, float], ...]  # start, the boundary vertices it bends at, goal [m]


def free_space(
    scenario: Scenario, *, door_closed: Mapping[str, bool] | None = None, quad_segs: int = QUAD_SEGS
) -> BaseGeometry:
    """F: where the disk of radius MinDim/2 fits (walls, obstacles and closed doors kept clear)."""
    rho = scenario.obj.min_dim / 2.0  # [m]
    xmin, ymin, xmax, ymax = scenario.bounds
    if xmax - xmin <= 2 * rho or ymax - ymin <= 2 * rho:
        return Polygon()
    inner = box(xmin + rho, ymin + rho, xmax - rho, ymax - rho)
    closed = door_closed or {}
    parts = [Polygon(p) for p in scenario.obstacles] + [
        Polygon(d.polygon) for d in scenario.doors if closed.get(d.name, d.closed)
    ]
    if not parts:
        return inner
    grown = shapely.union_all([p.buffer(rho, quad_segs=quad_segs) for p in parts])
    return inner.difference(grown)


def _reflex_vertices(poly: Polygon) -> tuple[Points, Points, Points]:
    """Vertices where F's interior angle exceeds pi, with their ring neighbours (prev, next)."""
    poly = orient(poly, sign=1.0)  # exterior CCW, holes CW: F lies left of every ring
    vs, prevs, nexts = [], [], []
    for ring in [poly.exterior, *poly.interiors]:
        c = np.asarray(ring.coords)[:-1]
        if len(c) < 3:
            continue
        a, b = np.roll(c, 1, axis=0), np.roll(c, -1, axis=0)
        cross = (c[:, 0] - a[:, 0]) * (b[:, 1] - c[:, 1]) - (c[:, 1] - a[:, 1]) * (b[:, 0] - c[:, 0])
        keep = cross < 0  # a right turn with F on the left: the boundary bulges into F
        vs.append(c[keep])
        prevs.append(a[keep])
        nexts.append(b[keep])
    if not vs:
        empty = np.empty((0, 2))
        return empty, empty, empty
    return np.concatenate(vs), np.concatenate(prevs), np.concatenate(nexts)


def _tangent(v: Points, prev: Points, nxt: Points, u: Points) -> npt.NDArray[np.bool_]:
    """Whether the line v-u leaves both ring neighbours of v on one side (rows of equal-length arrays)."""
    d = u - v
    s1 = d[:, 0] * (prev[:, 1] - v[:, 1]) - d[:, 1] * (prev[:, 0] - v[:, 0])
    s2 = d[:, 0] * (nxt[:, 1] - v[:, 1]) - d[:, 1] * (nxt[:, 0] - v[:, 0])
    return s1 * s2 >= 0


def continuous_shortest_path(
    scenario: Scenario,
    start: tuple[float, float],
    goal: tuple[float, float],
    *,
    door_closed: Mapping[str, bool] | None = None,
    quad_segs: int = QUAD_SEGS,
) -> ContinuousPath | None:
    """Shortest path [m] of the MinDim/2 disk from start to goal; None if either is outside F or apart."""
    free = free_space(scenario, door_closed=door_closed, quad_segs=quad_segs)
    p_start, p_goal = Point(start), Point(goal)
    tol = _COVER_TOL * max(1.0, *(abs(b) for b in scenario.bounds))
    region = next(
        (g for g in getattr(free, "geoms", [free]) if not g.is_empty and g.buffer(tol).covers(p_start)), None
    )
    if region is None:
        return None
    region_tol = region.buffer(tol)
    if not region_tol.covers(p_goal):
        return None
    if region_tol.covers(shapely.LineString([start, goal])):
        return ContinuousPath(float(np.hypot(goal[0] - start[0], goal[1] - start[1])), (start, goal))

    verts, prev, nxt = _reflex_vertices(region)
    # nodes: 0 = start, 1 = goal, then reflex vertices; ends are never tangent-tested
    pts = np.vstack([np.array([start, goal], dtype=float), verts])
    n = len(pts)
    is_vertex = np.arange(n) >= 2
    nb_prev = np.vstack([pts[:2], prev])
    nb_next = np.vstack([pts[:2], nxt])
    i, j = np.triu_indices(n, k=1)
    ok = (i != 0) | (j != 1)  # start-goal was tested above
    vi, vj = is_vertex[i], is_vertex[j]
    ok &= ~vi | _tangent(pts[i], nb_prev[i], nb_next[i], pts[j])
    ok &= ~vj | _tangent(pts[j], nb_prev[j], nb_next[j], pts[i])
    i, j = i[ok], j[ok]
    seg = shapely.linestrings(np.stack([pts[i], pts[j]], axis=1))
    shapely.prepare(region_tol)
    ok = shapely.covers(region_tol, seg)
    i, j = i[ok], j[ok]
    w = np.hypot(*(pts[j] - pts[i]).T)
    keep = w > 0  # coincident vertices add nothing (and sparse matrices drop zero weights)
    graph = coo_matrix((w[keep], (i[keep], j[keep])), shape=(n, n)).tocsr()
    dist, pred = dijkstra(graph, directed=False, indices=0, return_predecessors=True)
    if not np.isfinite(dist[1]):
        return None
    chain = [1]
    while chain[-1] != 0:
        chain.append(int(pred[chain[-1]]))
    points = tuple((float(pts[k, 0]), float(pts[k, 1])) for k in reversed(chain))
    return ContinuousPath(float(dist[1]), points)
