"""Generated worlds of any size, for benchmarks and tests: seeded, so a (size, seed) is always one world.

A square field at DENSITY robots per m^2 with scattered square obstacles, the comm range set for a
mean degree of about TARGET_DEGREE.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Sequence
from typing import Any

import numpy as np

from agent.core.classify import classify
from agent.core.types import SafetyClass
from sim_world.checks import Pose
from sim_world.reference.paper import plan
from sim_world.scenario import parse_scenario
from sim_world.world import World

DENSITY = 4.0  # [robots / m^2]
TARGET_DEGREE = 12.0


def generated_scenario(n: int, seed: int = 1) -> dict[str, Any]:
    """A scenario dict with n robots placed at random in a square field with square obstacles."""
    side = math.sqrt(n / DENSITY)  # [m]
    rng = np.random.default_rng(seed)
    obstacles = []
    for _ in range(max(1, int(side * side / 40))):
        cx, cy = rng.uniform(0.15 * side, 0.85 * side, size=2)
        h = rng.uniform(0.3, 1.0)  # half size [m]
        obstacles.append([[cx - h, cy - h], [cx + h, cy - h], [cx + h, cy + h], [cx - h, cy + h]])
    return {
        "name": f"generated-{n}",
        "bounds": [0.0, 0.0, side, side],
        "obstacles": obstacles,
        "object": {"length": 0.6, "width": 0.25},
        "comm_range": math.sqrt(TARGET_DEGREE / (math.pi * DENSITY)),
        "robots": {"count": n, "seed": seed, "min_separation": 0.05},
        "goal": 0,
        "start": 1,
    }


def corner_ids(poses: Sequence[Pose], side: float) -> tuple[int, int]:
    """(goal, start): the robots nearest the two opposite corners, a long path for a benchmark."""
    xy = np.array([(x, y) for x, y, _ in poses])
    goal = int(np.argmin(np.hypot(xy[:, 0] - side, xy[:, 1] - side)))
    start = int(np.argmin(np.hypot(xy[:, 0], xy[:, 1])))
    return goal, start


def generated_with_path(n: int, seed: int = 1) -> dict[str, Any]:
    """generated_scenario(n) with explicit robots, goal and start near opposite corners, both of class
    S (a robot right in a corner is often U, next to two walls, and would leave nothing to plan)."""
    data = generated_scenario(n, seed)
    scn = parse_scenario(data)
    world = World(scn)
    side = data["bounds"][2]
    xy = np.array([(x, y) for x, y, _ in scn.robots])

    def nearest_s(px: float, py: float, among: Collection[int] | None = None) -> int:
        order: list[int] = np.argsort(np.hypot(xy[:, 0] - px, xy[:, 1] - py)).tolist()
        for i in order:
            if (among is None or i in among) and classify(
                world.nearest_obstacle(i)[0], scn.obj
            ) is SafetyClass.S:
                return i
        raise ValueError("no S robot")

    goal = nearest_s(side, side)
    ref = plan(world, scn.obj, scn.cost, goal)
    data["goal"] = goal
    data["start"] = nearest_s(0.0, 0.0, {i for i, r in ref.robots.items() if r.cost is not None})
    data["robots"] = [list(p) for p in scn.robots]
    return data
