"""Smoothing a swept path by its robots (agent/core/swept/smoothing.py): never longer, still collision-free
on ground truth, and a straight corridor's zig-zag collapses to one move."""

from __future__ import annotations

import functools
import itertools
import math
import random
from typing import Any

import numpy as np
import pytest

from agent.core.swept.smoothing import smooth
from deploy.experiments.quality import smoothed_poses, swept_world
from sim_world.carry import clearances
from sim_world.reference.swept import State, SweptReference, swept_reference_carry
from sim_world.scenario import load_scenario, parse_scenario, shipped_scenarios
from sim_world.world import World


def swept(data: dict[str, Any]) -> World:
    return World(parse_scenario({"cost": {"alpha": 1.0, "torque": 0.5, "model": "swept"}, **data}))


def same_heading(a: float, b: float) -> bool:
    """The box's long axis at a and at b is the same line (headings repeat after pi)."""
    return math.isclose((a - b + math.pi / 2) % math.pi, math.pi / 2, abs_tol=1e-9)


def corridor() -> World:
    """A 0.6 m corridor along x, robots zig-zagging 2 cm about its axis, all facing +x."""
    return swept(
        {
            "name": "corridor",
            "bounds": [-0.5, -0.5, 8.5, 1.1],
            "obstacles": [[[0, -0.2], [8, -0.2], [8, 0], [0, 0]], [[0, 0.6], [8, 0.6], [8, 0.8], [0, 0.8]]],
            "object": {"length": 0.8, "width": 0.4},
            "comm_range": 1.2,
            "robots": [
                [0.5 + 0.5 * i, 0.3 + (0.0 if i in (0, 14) else 0.02 * (-1) ** i), 0.0] for i in range(15)
            ],
            "goal": 14,
            "start": 0,
        }
    )


SEEDS = range(4)


@functools.cache
def scattered(seed: int) -> tuple[World, SweptReference, tuple[State, ...]]:
    """A 4 x 4 m room with two square blocks and robots on a jittered 0.5 m grid around them; its
    swept reference and path."""
    rng = random.Random(seed)
    blocks = [(rng.uniform(0.8, 2.6), rng.uniform(0.8, 2.6)) for _ in range(2)]
    robots = [
        [x + rng.uniform(-0.1, 0.1), y + rng.uniform(-0.1, 0.1), rng.uniform(-math.pi, math.pi)]
        for x, y in itertools.product(np.arange(0.4, 3.7, 0.5), repeat=2)
        if not any(bx - 0.15 < x < bx + 0.75 and by - 0.15 < y < by + 0.75 for bx, by in blocks)
    ]
    world = swept(
        {
            "name": f"scattered{seed}",
            "bounds": [0, 0, 4, 4],
            "obstacles": [
                [[bx, by], [bx + 0.6, by], [bx + 0.6, by + 0.6], [bx, by + 0.6]] for bx, by in blocks
            ],
            "object": {"length": 0.6, "width": 0.3},
            "comm_range": 1.1,
            "robots": robots,
            "goal": len(robots) - 1,
            "start": 0,
        }
    )
    ref, states, _ = swept_reference_carry(world)
    return world, ref, tuple(states)


def test_a_straight_corridor_collapses_to_one_move() -> None:
    world = corridor()
    _, states, carry = swept_reference_carry(world)
    assert len(states) > 2 and carry["collision_free"]
    result = smooth(states, world.sense_all(), world.scenario.mission)
    positions = {(round(x, 9), round(y, 9)) for x, y, _ in result.keyframes}
    assert len(positions) == 2  # the start robot's and the goal robot's
    assert result.length == pytest.approx(7.0)
    assert result.planned > result.length


@pytest.mark.parametrize("seed", SEEDS)
def test_never_longer_and_collision_free_on_ground_truth(seed: int) -> None:
    world, ref, states = scattered(seed)
    if not states:
        pytest.skip("no swept path in this room")
    result, poses = smoothed_poses(world, states)
    planned = sum(
        math.dist(world.pose(a)[:2], world.pose(b)[:2]) for (a, _), (b, _) in itertools.pairwise(states)
    )
    assert result.planned == pytest.approx(planned)
    assert result.length <= result.planned + 1e-9
    clear = clearances(poses, world.scenario.obj, world.obstacle_geometry(), world.bounds)
    assert clear.min() > 0.0
    # it starts and ends where the plan does, holding the plan's first and last headings (mod pi)
    first, last = ref.heading(states[0]), ref.heading(states[-1])
    assert poses[0][:2] == pytest.approx(world.pose(states[0][0])[:2], abs=1e-9)
    assert poses[-1][:2] == pytest.approx(world.pose(states[-1][0])[:2], abs=1e-9)
    assert same_heading(poses[0][2], first) and same_heading(poses[-1][2], last)


def test_some_rooms_have_shortcuts() -> None:
    gains = []
    for seed in SEEDS:
        world, _, states = scattered(seed)
        if states:
            result = smooth(states, world.sense_all(), world.scenario.mission)
            gains.append(result.planned - result.length)
    assert len(gains) >= 2 and max(gains) > 0.05


def test_a_path_the_readings_do_not_plan_is_refused() -> None:
    world = corridor()
    with pytest.raises(ValueError, match="no admissible move"):
        smooth([(0, 0), (14, 0)], world.sense_all(), world.scenario.mission)  # not neighbours
    assert smooth([], world.sense_all(), world.scenario.mission).keyframes == ()


@pytest.mark.slow
def test_every_shipped_path_smoothed_stays_clear() -> None:
    smoothed = 0
    for name in shipped_scenarios():
        world = swept_world(load_scenario(name))
        _, states, _ = swept_reference_carry(world)
        if not states:
            continue
        result, poses = smoothed_poses(world, states)
        clear = clearances(poses, world.scenario.obj, world.obstacle_geometry(), world.bounds)
        assert clear.min() > 0.0, name
        assert result.length <= result.planned + 1e-9, name
        smoothed += 1
    assert smoothed >= 5  # fig11b alone has no swept path
