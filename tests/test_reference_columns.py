"""The paper model's reference planner as columns (sim_world/reference/columns/paper.py) against its
specification (sim_world/reference/paper.py plan): the same Reference, float for float, on every
shipped world and on random ones, with ties, zero-cost edges, removed robots and U goals."""

from __future__ import annotations

import copy
import math
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from toy_model import NAME as TOY
from worlds import random_scenario

from agent.core.types import CostParams, Metric
from deploy.launch.memory.lockstep import run_memory
from sim_world.generated_worlds import generated_scenario
from sim_world.reference.columns.paper import compare_columns, plan_columns
from sim_world.reference.paper import Reference, compare, plan
from sim_world.scenario import Scenario, load_scenario, parse_scenario, shipped_scenarios
from sim_world.world import World


def both(world: World, params: CostParams | None = None, goal: int | None = None) -> Reference:
    scn = world.scenario
    params = params or scn.cost
    goal = scn.goal if goal is None else goal
    spec = plan(world, scn.obj, params, goal)
    fast = plan_columns(world, scn.obj, params, goal)
    assert fast.hop_depth == spec.hop_depth
    assert fast.edge_costs == spec.edge_costs  # == on floats: bit for bit
    diff = [i for i in spec.robots if fast.robots.get(i) != spec.robots[i]]
    assert not diff, f"robot {diff[0]}: {fast.robots.get(diff[0])} != {spec.robots[diff[0]]}"
    assert fast.robots.keys() == spec.robots.keys()
    return spec


def paper(scenario: Scenario) -> Scenario:
    return scenario.with_model("paper") if scenario.cost.model != "paper" else scenario


@pytest.mark.parametrize("name", shipped_scenarios())
def test_every_shipped_world(name: str) -> None:
    world = World(paper(load_scenario(name)))
    ref = both(world)
    assert any(r.cost is not None for r in ref.robots.values())
    for door in world.door_names():  # and the world with each door the other way
        world.set_door(door, not world.door_closed(door))
        both(world)


@pytest.mark.parametrize("name", shipped_scenarios())
def test_every_shipped_world_under_other_costs(name: str) -> None:
    world = World(paper(load_scenario(name)))
    for params in (
        CostParams(alpha=0.0, torque=0.0),  # edges of cost 0: the hops decide
        CostParams(alpha=2.0, torque=0.3),
        CostParams(metric=Metric.HOPS),  # many exactly equal costs: the ids decide
        CostParams(model=TOY),  # a model's own edge cost, called per link
    ):
        both(world, params)


def test_a_goal_of_class_u_and_removed_robots() -> None:
    world = World(parse_scenario(random_scenario(3, 60, 1.0, 0.5, "euclidean", door_closed=True)))
    u_robots = [i for i, r in plan(world, world.scenario.obj, world.scenario.cost, 0).robots.items()
                if r.cls.value == "U"]  # fmt: skip
    assert u_robots
    ref = both(world, goal=u_robots[0])
    assert all(r.cost is None for r in ref.robots.values())
    for rid in (5, 17, 30):
        world.remove_robot(rid)
    world.add_robot(3.0, 3.5, 0.2)  # ids no longer 0..n-1
    both(world)
    both(world, goal=59)


def test_a_generated_world_of_2000_robots() -> None:
    scn = parse_scenario(generated_scenario(2000, seed=4))
    both(World(scn))
    both(World(scn), CostParams(alpha=0.0), goal=100)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    n=st.integers(1, 80),
    alpha=st.sampled_from([0.0, 0.5, 1.0, 4.0]),
    torque=st.sampled_from([0.0, 0.2, 1.0]),
    metric=st.sampled_from(["euclidean", "hops"]),
    door_closed=st.booleans(),
    goal=st.integers(0, 79),
    nearest=st.sampled_from([None, 1, 3, 6]),
)
def test_random_worlds(
    seed: int,
    n: int,
    alpha: float,
    torque: float,
    metric: str,
    door_closed: bool,
    goal: int,
    nearest: int | None,
) -> None:
    data = random_scenario(seed, n, alpha, torque, metric, door_closed)
    if nearest is not None:  # each robot senses only its nearest few (sensing.max_neighbours)
        data["sensing"] = {"max_neighbours": nearest}
    world = World(parse_scenario(data))
    both(world, goal=goal % n)


def _memory_result(world: World) -> dict:
    return run_memory(world, world.scenario.mission).result(world)


def _mutated(result: dict, seed: int) -> dict:
    """result with a few robots wrong, or nearly wrong, in every field compare checks."""
    rng = random.Random(seed)
    out = copy.deepcopy(result)
    robots = out["robots"]
    for r in rng.sample(robots, min(len(robots), 12)):
        field = rng.choice(["class", "theta", "cost", "hop", "neighbors"])
        if field == "class":
            r["class"] = rng.choice(["S", "SM", "U"])
        elif field == "theta":
            r["theta_d"] = None if r["theta_d"] is None and rng.random() < 0.5 else (
                (r["theta_d"] or 0.0) + rng.choice([5e-4, 1e-3, 1.9e-3, 2e-3, 2.1e-3, 0.5, math.pi - 1e-3])
            )  # fmt: skip
        elif field == "cost":
            r["cost"] = None if r["cost"] is None or rng.random() < 0.2 else (
                r["cost"] * (1 + rng.choice([1e-7, 5e-7, 1e-6, 2e-6, 1e-3]))
            )  # fmt: skip
        elif field == "hop":
            r["next_hop"] = rng.choice([None, -3, 10**6, *r["neighbors"]])
        else:
            r["neighbors"] = rng.sample(r["neighbors"], len(r["neighbors"]))[: rng.choice([None, -1])]
    return out


@pytest.mark.parametrize("name", shipped_scenarios())
def test_the_columns_judge_every_shipped_world_as_compare_does(name: str) -> None:
    world = World(paper(load_scenario(name)))
    ref = plan_columns(world, world.scenario.obj, world.scenario.cost, world.scenario.goal)
    result = _memory_result(world)
    assert compare_columns(result, ref) == compare(result, ref) == []
    for seed in range(25):
        wrong = _mutated(result, seed)
        assert compare_columns(wrong, ref) == compare(wrong, ref)
    fewer = copy.deepcopy(result)
    fewer["robots"].pop()
    assert compare_columns(fewer, ref) == compare(fewer, ref) != []


def test_edge_costs_as_columns_read_as_the_dict() -> None:
    world = World(parse_scenario(random_scenario(5, 50, 1.0, 0.5, "euclidean", door_closed=False)))
    scn = world.scenario
    spec, fast = plan(world, scn.obj, scn.cost, 0), plan_columns(world, scn.obj, scn.cost, 0)
    assert dict(fast.edge_costs) == spec.edge_costs and len(fast.edge_costs) == len(spec.edge_costs)
    u, v = next(iter(spec.edge_costs))
    assert fast.edge_costs[(u, v)] == spec.edge_costs[(u, v)] and (u, u) not in fast.edge_costs
    assert fast.edge_costs.get((-1, v)) is None and fast.edge_costs.get((u, 10**9)) is None
