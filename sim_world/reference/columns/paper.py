"""The paper model's reference planner as columns: sim_world/reference/paper.py `plan` (the
specification) over numpy arrays and scipy's Dijkstra, for swarms of 100,000 robots.

It returns the same Reference, float for float: the classes, gamma and the edge costs come from the same
operations on the same floats (math.hypot and math.atan2 per element where numpy's could round the last
bit differently), the costs from the same sums along the same shortest paths, and the tie-breaks are the
specification's: hops are the fewest among the exactly shortest paths (a search over the tight edges),
the next hop the first of the fewest hops, then the lowest id, among the candidates within
TIE_RELATIVE of the best. tests/test_reference_columns.py drives both on every shipped world.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from agent.core.geometry import mod_pi
from agent.core.paper.cost import ANGLE_NOISE, EdgeCost, edge_cost
from agent.core.paper.model import edge_cost_of
from agent.core.routes import TIE_RELATIVE
from agent.core.types import CostParams, Metric, ObjectSpec, SafetyClass
from sim_world.reference.paper import Reference, RobotTruth, compare, robot_problems
from sim_world.world import World

Floats = npt.NDArray[np.float64]
Ints = npt.NDArray[np.int64]
Bools = npt.NDArray[np.bool_]

_U, _SM, _S = 0, 1, 2  # class codes of this module's columns
_CLASSES = {_U: SafetyClass.U, _SM: SafetyClass.SM, _S: SafetyClass.S}


def plan_columns(world: World, obj: ObjectSpec, params: CostParams, goal: int) -> Reference:
    """sim_world/reference/paper.py plan(world, obj, params, goal), computed as columns."""
    links = world.links()  # the graph and obstacle distances without the robots' readings
    ids, src, dst, d_min = links.ids, links.src, links.dst, links.d_min
    n = len(ids)
    xy = links.poses[:, :2]
    code = np.where(d_min >= obj.max_dim / 2.0, _S, np.where(d_min >= obj.min_dim / 2.0, _SM, _U))
    gam = d_min / (obj.min_dim / 2.0)
    theta = np.full(n, np.nan)
    for k in np.flatnonzero(code == _SM).tolist():  # math.atan2, as the specification's
        (qx, qy), (x, y) = links.p_near[k].tolist(), xy[k].tolist()
        theta[k] = mod_pi(math.atan2(qy - y, qx - x) + math.pi / 2)
    bounds = np.searchsorted(src, np.arange(n + 1)).tolist()
    dst_ids = ids[dst].tolist()
    neighbors = [tuple(dst_ids[bounds[k] : bounds[k + 1]]) for k in range(n)]
    w, exists = _edge_costs(src, dst, xy, code, theta, params)
    src, dst, w = src[exists], dst[exists], w[exists]

    cost = np.full(n, np.inf)
    hops = np.full(n, -1, dtype=np.int64)
    g = int(np.searchsorted(ids, goal))
    if g < n and ids[g] == goal and code[g] != _U:
        # from the goal over reversed edges: C(u) = min_v w(u, v) + C(v)
        reverse = csr_matrix((w, (dst, src)), shape=(n, n))
        cost = np.asarray(dijkstra(reverse, indices=g), dtype=float)
        tight = np.isfinite(cost[dst]) & (cost[dst] + w == cost[src])
        on_tight = csr_matrix((np.ones(int(tight.sum())), (dst[tight], src[tight])), shape=(n, n))
        depth = np.asarray(dijkstra(on_tight, indices=g, unweighted=True), dtype=float)
        hops = np.where(np.isfinite(depth), depth, -1).astype(np.int64)
    reached = hops >= 0

    nxt = np.full(n, -1, dtype=np.int64)
    cand = reached[src] & reached[dst] & (src != g)
    cu, cv = src[cand], dst[cand]
    total = cost[cv] + w[cand]
    best = np.full(n, np.inf)
    np.minimum.at(best, cu, total)
    ok = total <= best[cu] + np.abs(best[cu]) * TIE_RELATIVE
    cu, cv = cu[ok], cv[ok]
    order = np.lexsort((cv, hops[cv], cu))  # fewest hops, then the lowest id (index order is id order)
    first = np.unique(cu[order], return_index=True)[1]
    nxt[cu[order][first]] = cv[order][first]

    id_list, nxt_l = ids.tolist(), nxt.tolist()
    cost_l, cls_l, gam_l = cost.tolist(), code.tolist(), gam.tolist()
    theta_l, reached_l = theta.tolist(), reached.tolist()
    robots = {
        i: RobotTruth(
            i,
            _CLASSES[cls_l[k]],
            theta_l[k] if cls_l[k] == _SM else None,
            gam_l[k],
            cost_l[k] if reached_l[k] else None,
            id_list[nxt_l[k]] if nxt_l[k] >= 0 else None,
            neighbors[k],
        )
        for k, i in enumerate(id_list)
    }
    return Reference(robots, int(hops.max(initial=0)), EdgeCosts(ids[src], ids[dst], w))


class EdgeCosts(Mapping[tuple[int, int], float]):
    """Reference.edge_costs as columns (the links by u, then v): a dict of a million (u, v) tuples
    takes longer to build and to read than the whole plan."""

    def __init__(self, u: Ints, v: Ints, w: Floats) -> None:
        self.u, self.v, self.w = u, v, w
        self._stride = int(max(u.max(initial=-1), v.max(initial=-1))) + 1
        self._keys = u * self._stride + v  # ascending: the links are sorted by u, then v

    def find(self, u: Ints, v: Ints) -> tuple[Floats, Bools]:
        """w(u[k], v[k]) for every k, and where that link is one (its w is 0.0 where it is not)."""
        inside = (u >= 0) & (u < self._stride) & (v >= 0) & (v < self._stride)
        key = np.where(inside, u * self._stride + v, -1)
        at = np.minimum(np.searchsorted(self._keys, key), max(len(self._keys) - 1, 0))
        found = inside & (self._keys[at] == key) if len(self._keys) else np.zeros(len(u), dtype=bool)
        return np.where(found, self.w[at] if len(self._keys) else 0.0, 0.0), found

    def __getitem__(self, link: tuple[int, int]) -> float:
        w, found = self.find(np.array([link[0]], dtype=np.int64), np.array([link[1]], dtype=np.int64))
        if not found[0]:
            raise KeyError(link)
        return float(w[0])

    def __iter__(self) -> Iterator[tuple[int, int]]:
        return zip(self.u.tolist(), self.v.tolist(), strict=True)

    def __len__(self) -> int:
        return len(self.u)


def compare_columns(
    result: dict[str, Any], ref: Reference, *, theta_tol: float = 2e-3, cost_rel: float = 1e-6
) -> list[str]:
    """sim_world/reference/paper.py compare(result, ref), the specification, which it asks only of
    the robots that may differ: columns find the others, each of whose checks passes with half its
    tolerance to spare (so no float of the columns' arithmetic can hide a problem)."""
    got = {r["id"]: r for r in result["robots"]}
    if set(got) != set(ref.robots) or not isinstance(ref.edge_costs, EdgeCosts):
        return compare(result, ref, theta_tol=theta_tol, cost_rel=cost_rel)
    ids = list(ref.robots)
    rows = [got[i] for i in ids]
    truths = list(ref.robots.values())
    doubt = np.array(
        [
            r["class"] != t.cls.value
            or (r["theta_d"] is None) != (t.theta_d is None)
            or (r["cost"] is None) != (t.cost is None)
            or tuple(r["neighbors"]) != t.neighbors
            or (t.cost is None and r["next_hop"] is not None)  # argmin_ok takes any hop None
            for r, t in zip(rows, truths, strict=True)
        ],
        dtype=bool,
    )
    theta = _column([r["theta_d"] for r in rows]), _column([t.theta_d for t in truths])
    gap = np.abs(theta[0] - theta[1]) % math.pi
    doubt |= np.isfinite(gap) & ~(np.minimum(gap, math.pi - gap) <= theta_tol / 2)
    cost, truth_cost = _column([r["cost"] for r in rows]), _column([t.cost for t in truths])
    doubt |= np.isfinite(cost) & ~(_close(cost, truth_cost, cost_rel) <= 0.5)
    # the next hop: one of the reference's optimal ones (Reference.argmin_ok)
    id_arr = np.array(ids, dtype=np.int64)
    hop = np.array([-1 if r["next_hop"] is None else r["next_hop"] for r in rows], dtype=np.int64)
    w, linked = ref.edge_costs.find(id_arr, hop)
    at = np.minimum(np.searchsorted(id_arr, hop), len(ids) - 1)
    known = linked & (id_arr[at] == hop)
    hop_cost = np.where(known, truth_cost[at], np.nan)
    judged = np.isfinite(truth_cost) & np.array([r["next_hop"] is not None for r in rows], dtype=bool)
    doubt |= judged & ~(_close(w + hop_cost, truth_cost, 1e-6) <= 0.5)
    problems: list[str] = []
    for k in np.flatnonzero(doubt).tolist():
        problems += robot_problems(rows[k], truths[k], ref, theta_tol, cost_rel)
    return problems


def _column(values: list[float | None]) -> Floats:
    return np.array([np.nan if v is None else v for v in values], dtype=float)


def _close(a: Floats, b: Floats, rel: float) -> Floats:
    """|a - b| over math.isclose's bound (rel, abs 1e-9): <= 1 where isclose holds; NaN stays NaN."""
    with np.errstate(invalid="ignore"):
        return np.abs(a - b) / np.maximum(rel * np.maximum(np.abs(a), np.abs(b)), 1e-9)


def _edge_costs(
    src: Ints, dst: Ints, xy: Floats, code: Ints, theta: Floats, params: CostParams
) -> tuple[Floats, Bools]:
    """w(u, v) along every link and where it exists: Table 1 (agent/core/paper/cost.py edge_cost) as
    columns, another model's edge cost called per link."""
    dx, dy = (xy[dst] - xy[src]).T
    if params.metric is Metric.HOPS:
        d = np.ones(len(src))
    else:  # math.hypot, as the specification's: numpy's may differ in the last bit
        d = np.fromiter(map(math.hypot, dx.tolist(), dy.tolist()), float, len(src))
    cost_fn = edge_cost_of(params)
    if cost_fn is not edge_cost:
        return _called(cost_fn, src, dst, d, code, theta, params)
    u_cls, v_cls = code[src], code[dst]
    exists = (u_cls != _U) & (v_cls != _U)
    force, tau, alpha = params.force, params.torque, params.alpha
    w = force * d  # into an S robot: free rotation
    minor = alpha * force * d
    to_sm = v_cls == _SM
    w = np.where(to_sm & (u_cls == _S), minor + tau * (math.pi / 2.0), w)  # the worst case, pi/2
    both = to_sm & (u_cls == _SM)
    gap = np.abs(theta[src[both]] - theta[dst[both]]) % math.pi
    gap = np.minimum(gap, math.pi - gap)
    gap[gap < ANGLE_NOISE] = 0.0
    w[both] = minor[both] + tau * gap
    return w, exists


def _called(
    cost_fn: EdgeCost, src: Ints, dst: Ints, d: Floats, code: Ints, theta: Floats, params: CostParams
) -> tuple[Floats, Bools]:
    """A model's own edge cost, called on every link as the specification calls it."""
    cls = [_CLASSES[c] for c in code.tolist()]
    th = [None if math.isnan(t) else t for t in theta.tolist()]
    got = [
        cost_fn(cls[u], th[u], cls[v], th[v], r, params)
        for u, v, r in zip(src.tolist(), dst.tolist(), d.tolist(), strict=True)
    ]
    exists = np.array([c is not None for c in got], dtype=bool)
    return np.array([0.0 if c is None else c for c in got], dtype=float), exists
