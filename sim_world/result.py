"""result.json: the run as an observer assembles it, global coordinates from the world's ground truth.

Agents report only what they know in their own frames (NodeReport); here the observer pairs each
report with the robot's true pose, so theta_d is turned into the global frame and the path drawn.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from agent.core.classify import classify
from agent.core.geometry import mod_pi
from agent.core.types import NodeReport, SafetyClass
from agent.messages import cost_to_map
from sim_world.graph import dijkstra
from sim_world.scenario import Scenario
from sim_world.world import World

RESULT_VERSION = 1


def follow_path(next_hop: Mapping[int, int | None], start: int, goal: int) -> list[int]:
    """start, next_hop(start), ... goal; empty if the chain breaks or loops before the goal."""
    path, seen = [start], {start}
    while path[-1] != goal:
        nxt = next_hop.get(path[-1])
        if nxt is None or nxt in seen:
            return []
        path.append(nxt)
        seen.add(nxt)
    return path


def path_length(path: list[int], poses: Mapping[int, tuple[float, float, float]]) -> float:
    return sum(
        math.hypot(poses[b][0] - poses[a][0], poses[b][1] - poses[a][1]) for a, b in itertools.pairwise(path)
    )


def shortest_length(world: World, start: int, goal: int) -> float | None:
    """P_shortest (reading note 7): the shortest Euclidean path over the traversable robots' graph."""
    obj = world.scenario.obj
    ok = {i for i in world.robot_ids() if classify(world.nearest_obstacle(i)[0], obj) is not SafetyClass.U}
    if start not in ok or goal not in ok:
        return None
    poses, adj = world.poses(), world.neighbors()

    def length(u: int, v: int) -> float | None:
        return math.hypot(poses[v][0] - poses[u][0], poses[v][1] - poses[u][1]) if v in ok else None

    return dijkstra(start, adj.__getitem__, length, target=goal)[0].get(goal)


def build_result(
    world: World,
    reports: Mapping[int, NodeReport],
    *,
    converged: bool,
    rounds: int,
    messages: int,
    bytes_sent: int,
    wall_s: float,
    transport: str,
) -> dict[str, Any]:
    scn: Scenario = world.scenario
    poses = world.poses()
    robots: list[dict[str, Any]] = []
    for i in world.robot_ids():
        x, y, heading = poses[i]
        rep = reports.get(i)
        robots.append(
            {
                "id": i,
                "x": x,
                "y": y,
                "heading": heading,
                "class": rep.cls.value if rep else None,
                "theta_d": mod_pi(rep.theta_d + heading) if rep and rep.theta_d is not None else None,
                "gamma": rep.gamma if rep else None,
                "cost": rep.cost if rep else None,
                "next_hop": rep.next_hop if rep else None,
                "neighbors": sorted(rep.neighbors) if rep else [],
            }
        )
    next_hop = {r["id"]: r["next_hop"] for r in robots}
    path = follow_path(next_hop, scn.start, scn.goal) if scn.start in poses and scn.goal in poses else []
    planned = path_length(path, poses)
    shortest = shortest_length(world, scn.start, scn.goal) if path else None
    gam = {r["id"]: r["gamma"] for r in robots}
    return {
        "version": RESULT_VERSION,
        "scenario": scn.name,
        "transport": transport,
        "converged": converged,
        "rounds": rounds,
        "start": scn.start,
        "goal": scn.goal,
        "cost_params": cost_to_map(scn.cost),
        "doors": {d.name: world.door_closed(d.name) for d in scn.doors},
        "robots": robots,
        "path": path,
        "path_cost": next((r["cost"] for r in robots if r["id"] == scn.start), None) if path else None,
        "path_length": planned,
        "shortest_length": shortest,
        # psi = P_shortest / P_planned; a start that is the goal has psi 1, no path has psi 0.
        "psi": (shortest / planned if planned > 0 else 1.0) if path and shortest is not None else 0.0,
        "path_gamma": sum(gam[i] for i in path) / len(path) if path else 0.0,
        "messages": messages,
        "bytes": bytes_sent,
        "wall_s": wall_s,
    }


def write_result(out_dir: Path, result: dict[str, Any]) -> Path:
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "result.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(result, indent=1))
    tmp.replace(path)  # a reader never sees half a file
    return path
