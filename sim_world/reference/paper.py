"""The Truth of the models over robots (agent/core/paper/model.py EdgeModel): the centralized oracle,
Dijkstra on the ground-truth graph with the model's own edge cost; the start's path along the robots'
next hops; the object carried along it by the paper's headings (section 3.3).

The oracle works in global coordinates straight from the world, so it shares with the agents only the
definitions (classification thresholds and the edge cost), not the frame conversions or the distributed
rounds it is there to check.

Carrying, section 3.3: the object starts at the start robot with its long axis along the bearing to the
next hop (at an SM start: that robot's theta_d or theta_d + pi, whichever is nearer the bearing); at an
SM robot it lies at theta_d or theta_d + pi, whichever is nearer its heading; at an S robot, where it
turns freely, it turns in place onto the heading of its next link (the link's bearing toward an S
robot, the next robot's theta_d toward an SM one) and translates at it. Only an SM -> SM link, whose
ends both forbid a free turn, turns along the link, linearly with the distance travelled (the paper
says where the object must be aligned there, not when it turns). Classes and theta_d come from the
world's ground truth (the same rule as the robots').
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from agent.core.classify import classify, gamma, theta_d
from agent.core.geometry import delta, mod_pi
from agent.core.paper.model import edge_cost_of
from agent.core.routes import TIE_RELATIVE
from agent.core.types import CostParams, NodeReport, ObjectSpec, SafetyClass
from sim_world.carry import Floats, carry_block, keyframes_to_poses, turn
from sim_world.graph import dijkstra
from sim_world.reference.truth import Planned
from sim_world.result import follow_path
from sim_world.world import World


@dataclass(frozen=True)
class RobotTruth:
    id: int
    cls: SafetyClass
    theta_d: float | None  # [rad] global, in [0, pi)
    gamma: float
    cost: float | None
    next_hop: int | None
    neighbors: tuple[int, ...]


@dataclass(frozen=True)
class Reference:
    robots: dict[int, RobotTruth]
    hop_depth: int  # deepest robot of the reference tree, in hops from the goal
    edge_costs: Mapping[tuple[int, int], float]  # w(u, v) for every traversable directed edge

    def argmin_ok(self, u: int, v: int | None, rel: float = 1e-6) -> bool:
        """True if v is one of u's optimal next hops (any of several equal ones will do)."""
        cu = self.robots[u].cost
        if v is None or cu is None:
            return v is None
        w = self.edge_costs.get((u, v))
        cv = self.robots[v].cost if v in self.robots else None
        if w is None or cv is None:
            return False
        return math.isclose(w + cv, cu, rel_tol=rel, abs_tol=1e-9)


def plan(world: World, obj: ObjectSpec, params: CostParams, goal: int) -> Reference:
    """The tree of params' model (Table 1, or the edge cost of another model over robots)."""
    edge_cost = edge_cost_of(params)
    ids = world.robot_ids()
    poses = world.poses()
    adjacency = world.neighbors()
    cls: dict[int, SafetyClass] = {}
    theta: dict[int, float | None] = {}
    gam: dict[int, float] = {}
    for i in ids:
        d_min, (qx, qy) = world.nearest_obstacle(i)
        x, y, _ = poses[i]
        cls[i] = classify(d_min, obj)
        gam[i] = gamma(d_min, obj)
        # The wall's direction is orthogonal to the line from the robot to its nearest point.
        theta[i] = mod_pi(math.atan2(qy - y, qx - x) + math.pi / 2) if cls[i] is SafetyClass.SM else None

    w: dict[tuple[int, int], float] = {}
    for u in ids:
        xu, yu, _ = poses[u]
        cu, tu = cls[u], theta[u]
        for v in adjacency[u]:
            xv, yv, _ = poses[v]
            c = edge_cost(cu, tu, cls[v], theta[v], math.hypot(xv - xu, yv - yu), params)
            if c is not None:
                w[(u, v)] = c

    # Dijkstra from the goal over reversed edges: C(u) = min_v w(u, v) + C(v), with hops as the
    # tie-break the agents use, so zero-cost edges cannot make the tree loop. Reversed: from v to the
    # robots that hear v (a link is one-way where a robot senses only its nearest few).
    heard_by: dict[int, list[int]] = {i: [] for i in ids}
    for u in ids:
        for v in adjacency[u]:
            heard_by[v].append(u)
    cost: dict[int, float] = {}
    hops: dict[int, int] = {}
    if goal in cls and cls[goal] is not SafetyClass.U:
        cost, hops = dijkstra(goal, heard_by.__getitem__, lambda v, u: w.get((u, v)))

    next_hop: dict[int, int | None] = {}
    for u in ids:
        if u not in cost or u == goal:
            next_hop[u] = None
            continue
        cands = [(cost[v] + w[(u, v)], hops[v] + 1, v) for v in adjacency[u] if v in cost and (u, v) in w]
        best = min(c for c, _, _ in cands)
        next_hop[u] = min((h, v) for c, h, v in cands if c <= best + abs(best) * TIE_RELATIVE)[1]

    hop_depth = max(hops.values(), default=0)
    robots = {
        i: RobotTruth(i, cls[i], theta[i], gam[i], cost.get(i), next_hop[i], tuple(adjacency[i])) for i in ids
    }
    return Reference(robots, hop_depth, w)


def compare(
    result: dict[str, Any], ref: Reference, *, theta_tol: float = 2e-3, cost_rel: float = 1e-6
) -> list[str]:
    """Every way a run's result.json differs from the reference; empty when they agree."""
    problems: list[str] = []
    got = {r["id"]: r for r in result["robots"]}
    if set(got) != set(ref.robots):
        problems.append(f"robot ids differ: run {sorted(set(got) ^ set(ref.robots))} not in both")
    for i, truth in ref.robots.items():
        r = got.get(i)
        if r is not None:
            problems += robot_problems(r, truth, ref, theta_tol, cost_rel)
    return problems


def robot_problems(
    r: Mapping[str, Any], truth: RobotTruth, ref: Reference, theta_tol: float, cost_rel: float
) -> list[str]:
    """How one robot of result.json differs from the reference (compare's, robot by robot)."""
    i = truth.id
    problems: list[str] = []
    if r["class"] != truth.cls.value:
        problems.append(f"robot {i}: class {r['class']}, reference {truth.cls.value}")
    if (r["theta_d"] is None) != (truth.theta_d is None) or (
        truth.theta_d is not None and delta(r["theta_d"], truth.theta_d) > theta_tol
    ):
        problems.append(f"robot {i}: theta_d {r['theta_d']}, reference {truth.theta_d}")
    if tuple(sorted(r["neighbors"])) != truth.neighbors:
        problems.append(f"robot {i}: neighbors {sorted(r['neighbors'])}, reference {list(truth.neighbors)}")
    if (r["cost"] is None) != (truth.cost is None) or (
        truth.cost is not None and not math.isclose(r["cost"], truth.cost, rel_tol=cost_rel, abs_tol=1e-9)
    ):
        problems.append(f"robot {i}: cost {r['cost']}, reference {truth.cost}")
    elif not ref.argmin_ok(i, r["next_hop"]):
        problems.append(f"robot {i}: next_hop {r['next_hop']} is not an optimal next hop")
    return problems


class PaperTruth:
    def plan(self, world: World, *, sensed: bool = False) -> Reference:
        # plan's columns (the same Reference; tests/test_reference_columns.py), which import this module
        from sim_world.reference.columns.paper import plan_columns

        scn = world.scenario  # the robots classify from their obstacle distance, which has no noise
        return plan_columns(world, scn.obj, scn.cost, scn.goal)

    def robot(self, report: object) -> tuple[NodeReport | None, dict[str, Any]]:
        return (report if isinstance(report, NodeReport) else None), {}

    def path(
        self, reports: Mapping[int, Any], robots: Sequence[Mapping[str, Any]], start: int, goal: int
    ) -> tuple[list[int], None]:
        return follow_path({r["id"]: r["next_hop"] for r in robots}, start, goal), None

    def carry(
        self, world: World, path: Sequence[int], states: Sequence[Any] | None, reference: Planned | None
    ) -> dict[str, Any]:
        return paper_carry(world, path)

    def problems(
        self, result: Mapping[str, Any], world: World, reference: Planned | None
    ) -> tuple[list[str], Reference]:
        from sim_world.reference.columns.paper import compare_columns  # (see plan)

        ref = reference if isinstance(reference, Reference) else self.plan(world)
        return compare_columns(dict(result), ref), ref

    def guide(self, world: World, reports: Mapping[int, Any]) -> Any:
        from sim_world.transport.paper import PaperGuide  # (it imports the stepper, which needs carry)

        return PaperGuide(world, reports)


PAPER_TRUTH = PaperTruth()


def paper_keyframes(world: World, path: Sequence[int]) -> Floats:
    """Keyframes of the paper model's motion along `path` (robot ids, start to goal): one per robot
    reached, and a turn in place at each S robot whose next link wants another heading."""
    if not path:
        return np.empty((0, 3))
    obj = world.scenario.obj
    poses = world.poses()
    xy = np.array([poses[i][:2] for i in path], dtype=float)
    aligned = [_aligned(world, rid, obj) for rid in path]
    if len(path) == 1:  # the start is the goal: no next hop to face, only its own class
        return np.array([[xy[0, 0], xy[0, 1], aligned[0] or 0.0]])
    bearing = np.arctan2(np.diff(xy[:, 1]), np.diff(xy[:, 0]))
    heading = float(bearing[0])
    if aligned[0] is not None:  # the paper picks, of theta_d and theta_d + pi, the one nearer the next hop
        heading += turn(heading, aligned[0])
    keys = [(xy[0, 0], xy[0, 1], heading)]
    for k in range(len(path) - 1):
        nxt = aligned[k + 1]
        if aligned[k] is None:
            # At an S robot the whole rotating footprint fits (d_min >= MaxDim/2), so every turn the
            # next link needs is made here, in place, where it cannot collide; the link then
            # translates at one heading: along the link into an S robot, at theta_d into an SM one.
            heading += turn(heading, float(bearing[k]) if nxt is None else nxt)
            keys.append((xy[k, 0], xy[k, 1], heading))
        elif nxt is not None:
            # SM -> SM: neither end may turn freely and the paper names no place for the turn
            heading += turn(heading, nxt)
        keys.append((xy[k + 1, 0], xy[k + 1, 1], heading))
    return np.array(keys)


def _aligned(world: World, rid: int, obj: ObjectSpec) -> float | None:
    """theta_d [rad, global] of an SM robot on ground truth; None where the object need not align."""
    d_min, (qx, qy) = world.nearest_obstacle(rid)
    if classify(d_min, obj) is not SafetyClass.SM:
        return None
    x, y, _ = world.pose(rid)
    return theta_d(math.atan2(qy - y, qx - x))


def paper_carry(world: World, path: Sequence[int]) -> dict[str, Any]:
    """The carry block of the paper model's path (robot ids, start to goal; empty: no path)."""
    return carry_block(keyframes_to_poses(paper_keyframes(world, path)), world.scenario.obj, world)
