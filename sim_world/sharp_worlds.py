"""Random worlds whose obstacles are hard for a range scan: rectangles, thin walls, wedges and sharp
triangles, at random angles, with random beams and noise. sim_world/resolution.py judges them;
tests/test_resolution.py and `python -m deploy.experiments.resolution` carry their trees on ground truth.

A pure function of its seed: the same seed gives the same scenario.
"""

from __future__ import annotations

import math
import random
from typing import Any

from shapely.geometry import Point, Polygon

SIDE = 4.0  # [m] the arena is SIDE x SIDE
KINDS = ("rectangle", "thin wall", "wedge", "sharp triangle")


def _shape(rng: random.Random, kind: str) -> list[tuple[float, float]]:
    """One obstacle's outline about the origin, before it is turned and placed."""
    if kind == "rectangle":
        w, h = rng.uniform(0.2, 1.0), rng.uniform(0.2, 1.0)
        return [(-w / 2, -h / 2), (w / 2, -h / 2), (w / 2, h / 2), (-w / 2, h / 2)]
    if kind == "thin wall":
        length, t = rng.uniform(0.4, 1.6), rng.uniform(0.005, 0.04)
        return [(-length / 2, -t / 2), (length / 2, -t / 2), (length / 2, t / 2), (-length / 2, t / 2)]
    if kind == "wedge":  # a long isosceles triangle with its tip at the origin
        tip, length = math.radians(rng.uniform(3.0, 25.0)), rng.uniform(0.4, 1.2)
        half = length * math.tan(tip / 2)
        return [(0.0, 0.0), (length, -half), (length, half)]
    # a sharp triangle: one angle small, the others at random
    a = math.radians(rng.uniform(5.0, 30.0))
    b = math.radians(rng.uniform(30.0, 180.0 - math.degrees(a) - 20.0))
    base = rng.uniform(0.3, 0.9)
    # vertices (0, 0) with angle a, (base, 0) with angle b
    apex_d = base * math.sin(b) / math.sin(a + b)
    return [(0.0, 0.0), (base, 0.0), (apex_d * math.cos(a), apex_d * math.sin(a))]


def sharp_world(seed: int, model: str, robots: int = 40) -> dict[str, Any]:
    """A scenario (the format's JSON) for cost model `model`: 2 to 8 obstacles of KINDS, `robots` robots
    scattered where they are clear of them, start and goal far apart."""
    rng = random.Random(seed)
    obstacles: list[Polygon] = []
    for _ in range(rng.randint(2, 8)):
        kind = rng.choice(KINDS)
        th = rng.uniform(0, 2 * math.pi)
        cx, cy = rng.uniform(0.6, SIDE - 0.6), rng.uniform(0.6, SIDE - 0.6)
        c, s = math.cos(th), math.sin(th)
        pts = [(cx + c * x - s * y, cy + s * x + c * y) for x, y in _shape(rng, kind)]
        poly = Polygon(pts)
        if poly.is_valid and all(0.0 < x < SIDE and 0.0 < y < SIDE for x, y in pts):
            obstacles.append(poly)
    obj = {"length": rng.uniform(0.25, 0.6), "width": rng.uniform(0.08, 0.2)}
    keep = math.hypot(obj["length"], obj["width"]) / 4
    poses: list[list[float]] = []
    tries = 0
    while len(poses) < robots and tries < 20 * robots:
        tries += 1
        x, y = rng.uniform(0.1, SIDE - 0.1), rng.uniform(0.1, SIDE - 0.1)
        if all(poly.distance(Point(x, y)) > keep for poly in obstacles) and all(
            math.hypot(x - p[0], y - p[1]) > 0.15 for p in poses
        ):
            poses.append([x, y, rng.uniform(-math.pi, math.pi)])
    goal = max(range(len(poses)), key=lambda i: poses[i][0] + poses[i][1])
    start = min(range(len(poses)), key=lambda i: poses[i][0] + poses[i][1])
    return {
        "name": f"sharp_{seed}",
        "bounds": [0.0, 0.0, SIDE, SIDE],
        "obstacles": [[list(p) for p in poly.exterior.coords[:-1]] for poly in obstacles],
        "object": obj,
        "comm_range": rng.uniform(0.9, 1.4),
        "robots": poses,
        "goal": goal,
        "start": start,
        "cost": {"alpha": 2.0, "torque": 1.0, "model": model},
        "sensing": {
            "scan": {
                "beams": rng.choice((24, 36, 60, 90, 180)),
                "noise": rng.choice((0.0, 0.0, 0.002, 0.01)),
                "seed": seed,
            }
        },
    }
