"""result.json's P_shortest as columns (sim_world/result.py shortest_length) against its specification
(shortest_length_spec, a Python Dijkstra): the same float on every shipped world, doors both ways,
every start and goal of a few, U ones, removed robots and robots on the same spot."""

from __future__ import annotations

import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from worlds import random_scenario

from sim_world.generated_worlds import generated_with_path
from sim_world.result import shortest_length, shortest_length_spec
from sim_world.scenario import load_scenario, parse_scenario, shipped_scenarios
from sim_world.world import World


def same(world: World, pairs: list[tuple[int, int]]) -> list[float | None]:
    out = []
    for start, goal in pairs:
        spec = shortest_length_spec(world, start, goal)
        fast = shortest_length(world, start, goal)
        assert fast == spec, (start, goal, fast, spec)  # == on floats: bit for bit
        out.append(spec)
    return out


def pairs_of(world: World, k: int, seed: int) -> list[tuple[int, int]]:
    scn, ids = world.scenario, world.robot_ids()
    rng = random.Random(seed)
    return [(scn.start, scn.goal), (scn.goal, scn.start), (scn.start, scn.start), (ids[0], 10**6)] + [
        (rng.choice(ids), rng.choice(ids)) for _ in range(k)
    ]


@pytest.mark.parametrize("name", shipped_scenarios())
def test_every_shipped_world(name: str) -> None:
    world = World(load_scenario(name))
    lengths = same(world, pairs_of(world, 6, 1))
    assert lengths[0] is not None or name.startswith("fig11b")
    for door in world.door_names():  # and the world with each door the other way
        world.set_door(door, not world.door_closed(door))
        same(world, pairs_of(world, 6, 2))


def test_a_generated_world_and_removed_robots() -> None:
    world = World(parse_scenario(generated_with_path(1500)))
    same(world, pairs_of(world, 4, 3))
    for rid in (5, 17, world.scenario.goal):
        world.remove_robot(rid)
    world.add_robot(*world.pose(20)[:2], 0.0)  # on another robot's spot: a link of length 0
    same(world, pairs_of(world, 4, 4) + [(20, max(world.robot_ids()))])


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 60), door_closed=st.booleans())
def test_random_worlds(seed: int, n: int, door_closed: bool) -> None:
    world = World(parse_scenario(random_scenario(seed, n, 1.0, 0.5, "euclidean", door_closed)))
    same(world, pairs_of(world, 5, seed))
