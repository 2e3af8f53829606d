"""Random networks in a scenario's environment, and the comm range or robot count for a mean degree.

A random network keeps the scenario's start and goal robots where they are (ids 0 and 1) and scatters
the others uniformly (the scenario format's seeded placement, min_separation 0): the mission stays the
same, only the sampling changes. Everything here is a pure function of its arguments: the same seeds
give the same networks.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import numpy.typing as npt

from sim_world.scenario import Scenario, parse_scenario
from sim_world.world import World

CALIBRATION_DEGREE = 40.0  # the count-mode calibration places robots for about this mean degree...
CALIBRATION_PLACEMENTS = 4  # ...this many times, and averages


def derived_seed(*parts: int) -> int:
    """A placement seed from (base seed, sweep, index...): independent streams, stable across runs."""
    return int(np.random.SeedSequence([int(p) for p in parts]).generate_state(1)[0])


def random_network(scenario: Scenario, count: int, seed: int, comm_range: float | None = None) -> Scenario:
    """The scenario with `count` robots: its start (id 0) and goal (id 1) kept, the others at random."""
    if count < 2:
        raise ValueError(f"a network needs at least the start and the goal robot, got count={count}")
    data = scenario.to_json()
    data["events"] = []
    data["robots"] = {"count": max(count - 2, 1), "seed": seed}
    data["start"] = data["goal"] = 0  # the real ones are prepended below
    placed = parse_scenario(data, where=scenario.name).robots[: count - 2]
    robots = (scenario.robots[scenario.start], scenario.robots[scenario.goal], *placed)
    return replace(
        scenario,
        robots=robots,
        start=0,
        goal=1,
        events=(),
        comm_range=scenario.comm_range if comm_range is None else comm_range,
    )


def mean_degree(world: World) -> float:
    """Mean number of line-of-sight neighbours per live robot (0 for an empty world)."""
    neighbors = world.neighbors()
    return sum(len(v) for v in neighbors.values()) / max(len(neighbors), 1)


def _link_lengths(scenario: Scenario) -> npt.NDArray[np.float64]:
    """Sorted lengths [m] of every line-of-sight pair, up to a range that covers the longest asked."""
    world = World(scenario)
    poses = world.poses()
    out: list[float] = []
    for u, nbs in world.neighbors().items():
        x, y, _ = poses[u]
        out.extend(math.hypot(poses[v][0] - x, poses[v][1] - y) for v in nbs if v > u)
    return np.sort(np.array(out, dtype=np.float64))


def range_for_degree(scenario: Scenario, degree: float) -> float:
    """The comm range [m] that gives this swarm the mean degree closest to `degree` (LOS links only)."""
    n = len(scenario.robots)
    links = round(degree * n / 2)  # mean degree = 2 * links / n
    if links < 1:
        return scenario.comm_range * 1e-6
    xmin, ymin, xmax, ymax = scenario.bounds
    r = 2.0 * math.sqrt(degree * (xmax - xmin) * (ymax - ymin) / (math.pi * n))
    diag = math.hypot(xmax - xmin, ymax - ymin)
    while True:
        lengths = _link_lengths(replace(scenario, comm_range=r))
        if len(lengths) >= links or r >= diag:
            return float(lengths[min(links, len(lengths)) - 1]) if len(lengths) else r
        r = min(2 * r, diag)


def degree_per_robot(scenario: Scenario, seed: int) -> float:
    """Mean degree / (count - 1) at the scenario's range: the chance that two robots are linked.

    Measured on a few seeded placements dense enough (mean degree ~40) to count many links; uniform
    placement makes the mean degree (count - 1) times this chance, whatever the count.
    """
    xmin, ymin, xmax, ymax = scenario.bounds
    guess = min(1.0, math.pi * scenario.comm_range**2 / ((xmax - xmin) * (ymax - ymin)))
    n = int(min(3000, max(200, round(CALIBRATION_DEGREE / guess) + 1)))
    links = 0
    for k in range(CALIBRATION_PLACEMENTS):
        nbs = World(random_network(scenario, n, derived_seed(seed, k))).neighbors()
        links += sum(len(v) for v in nbs.values())
    return links / (CALIBRATION_PLACEMENTS * n) / (n - 1)


def count_for_degree(per_robot: float, degree: float) -> int:
    """The robot count whose expected mean degree is `degree`, given degree_per_robot()'s chance."""
    return max(2, round(degree / per_robot) + 1)
