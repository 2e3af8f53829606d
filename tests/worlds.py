"""Worlds shared by several test modules."""

from __future__ import annotations


def random_scenario(seed: int, n: int, alpha: float, torque: float, metric: str, door_closed: bool) -> dict:
    return {
        "name": f"random-{seed}",
        "bounds": [0, 0, 6, 4],
        "obstacles": [
            [[1.5, 1.0], [2.5, 1.0], [2.5, 3.0], [1.5, 3.0]],
            [[3.5, 0.0], [4.0, 0.0], [4.0, 1.8], [3.5, 1.8]],
        ],
        "doors": [
            {"name": "d", "polygon": [[3.5, 2.5], [4.0, 2.5], [4.0, 4.0], [3.5, 4.0]], "closed": door_closed}
        ],
        "object": {"length": 0.5, "width": 0.2},
        "comm_range": 0.9,
        "robots": {"count": n, "seed": seed, "min_separation": 0.05},
        "goal": 0,
        "start": n - 1,
        "cost": {"alpha": alpha, "force": 1.0, "torque": torque, "metric": metric},
    }
