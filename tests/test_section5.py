"""Section 5 of the paper, reproduced and fixed: the two failures of its model, on ground truth.

Fig. 11a: the worst-case pi/2 of every S -> SM move makes the paper's model take the route with fewer
S -> SM moves, although the other one is shorter and needs no more rotation; the swept model, which
charges the actual rotation, takes the other. Fig. 11b: in a narrow L the paper's path cannot be
followed by the box (reported colliding); the swept model finds no path there.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

import sim_world
from deploy.launch.memory.lockstep import run_memory
from sim_world.carry import carry_block
from sim_world.generated_worlds import generated_with_path
from sim_world.reference.swept import plan as swept_plan
from sim_world.reference.swept import swept_poses, swept_reference_carry
from sim_world.scenario import load_scenario, parse_scenario
from sim_world.world import World

LEFT, RIGHT = [2, 3, 4, 5], [6, 7, 8, 9]


def fig11a_like(model: str) -> World:
    """Start (0) at the bottom, goal (1) at the top, a block between them. Left route at x = -1.5:
    open but for two short walls at 0.4 m from robots 2 and 4 (SM), robots 3 and 5 S. Right route
    at x = 1.6, 0.17 m longer: a long wall 0.4 m from every robot (all SM). Every robot faces +x, so
    heading bin 6 is vertical for all of them."""
    return World(
        parse_scenario(
            {
                "name": "fig11a_like",
                "bounds": [-3, -1, 3, 6],
                "obstacles": [
                    [[-0.6, 1.5], [0.6, 1.5], [0.6, 3.5], [-0.6, 3.5]],
                    [[2.0, 0.5], [2.1, 0.5], [2.1, 4.5], [2.0, 4.5]],
                    [[-2.0, 0.8], [-1.9, 0.8], [-1.9, 1.2], [-2.0, 1.2]],
                    [[-2.0, 2.8], [-1.9, 2.8], [-1.9, 3.2], [-2.0, 3.2]],
                ],
                "object": {"length": 0.8, "width": 0.4},
                "comm_range": 1.9,
                "robots": [[0, 0, 0], [0, 5, 0]]
                + [[-1.5, y, 0] for y in (1, 2, 3, 4)]
                + [[1.6, y, 0] for y in (1, 2, 3, 4)],
                "goal": 1,
                "start": 0,
                "cost": {"alpha": 1.0, "force": 1.0, "torque": 1.0, "model": model},
            }
        )
    )


def paper_result(world: World) -> dict[str, Any]:
    return run_memory(world, world.scenario.mission).result(world)


def test_fig11a_the_paper_model_takes_the_penalised_route():
    result = paper_result(fig11a_like("paper"))
    robots = {r["id"]: r for r in result["robots"]}
    assert [robots[i]["class"] for i in RIGHT] == ["SM"] * 4
    assert [robots[i]["class"] for i in LEFT] == ["SM", "S", "SM", "S"]
    # left: two S -> SM moves at pi/2 each; right: one, though the right route is longer
    assert result["path"] == [0, *RIGHT, 1]
    assert result["path_cost"] == pytest.approx(result["path_length"] + 3.141592653589793 / 2)
    assert result["psi"] < 1.0  # the shorter left route was there
    assert result["carry"]["collision_free"] is True  # here the penalty costs length, not a collision


def test_fig11a_the_swept_model_takes_the_other_route_collision_free():
    world = fig11a_like("swept")
    ref, path, carry = swept_reference_carry(world)
    assert [rid for rid, _ in path] == [0, *LEFT, 1]
    assert carry["collision_free"] is True and carry["min_clearance"] > 0.0
    poses = carry["poses"]
    assert poses[0][:2] == pytest.approx([0, 0]) and poses[-1][:2] == pytest.approx([0, 5])
    # the object needs no turn at all (it runs up the left side at one heading, nearly upright): the
    # swept cost is the route's length, below what the paper's model charges for the right route
    length = sum(
        math.dist(world.pose(a)[:2], world.pose(b)[:2]) for (a, _), (b, _) in itertools.pairwise(path)
    )
    assert ref.cost[path[0]] == pytest.approx(length)
    assert ref.cost[path[0]] < paper_result(fig11a_like("paper"))["path_cost"]


def test_the_shipped_fig11a_at_alpha_1_tau_1_the_swept_model_takes_the_left_route_collision_free():
    # Robots 2 and 4 leave the box a few degrees of play only (a heading moved into that gap) and the
    # box gets from the start past the block's corner into robot 2 only by turning on its way (option C).
    data = load_scenario("fig11a_rotation_penalty").to_json()
    data["cost"] |= {"alpha": 1.0, "torque": 1.0, "model": "swept"}
    ref, path, carry = swept_reference_carry(World(parse_scenario(data)))
    assert [rid for rid, _ in path] == [0, *LEFT, 1]
    assert carry["collision_free"] is True and carry["min_clearance"] > 0.0
    assert ref.move(path[0], path[1]).option == "C"


def test_fig11b_the_paper_path_collides_and_the_swept_model_finds_none():
    scn = load_scenario("fig11b_rotation_collision")
    world = World(scn)
    result = paper_result(world)
    assert result["path"] and result["carry"]["collision_free"] is False
    assert result["carry"]["min_clearance"] == 0.0
    data = scn.to_json()
    data["cost"]["model"] = "swept"
    _, path, carry = swept_reference_carry(World(parse_scenario(data)))
    assert path == [] and carry == {"poses": [], "collision_free": True, "min_clearance": None}


def swept_data(data: dict[str, Any], **cost: float) -> dict[str, Any]:
    return data | {"cost": data.get("cost", {}) | cost | {"model": "swept"}}


SHIPPED = sorted(p.stem for p in (Path(sim_world.__file__).parent / "scenarios").glob("*.json"))
WORLDS = [
    *((name, lambda name=name: swept_data(load_scenario(name).to_json())) for name in SHIPPED),
    ("fig11a_at_alpha_1_tau_1", lambda: swept_data(load_scenario("fig11a_rotation_penalty").to_json(), alpha=1.0, torque=1.0)),
    *((f"generated_60_{seed}", lambda seed=seed: swept_data(generated_with_path(60, seed), alpha=2.0, torque=1.0)) for seed in (1, 2, 3)),
]  # fmt: skip
NO_PATH = {"fig11b_rotation_collision"}  # the box cannot turn its narrow L: there is none
# worlds known to have a swept path from their start (a world added to the folder need not)
HAS_PATH = {"fig5_simple", "fig6_complex", "fig8_doors", "fig9_arena", "fig11a_rotation_penalty"}


@pytest.mark.slow
@pytest.mark.parametrize(("name", "data"), WORLDS, ids=[name for name, _ in WORLDS])
def test_every_swept_path_is_collision_free_on_ground_truth(name: str, data: Callable[[], dict[str, Any]]):
    """Target 1 of the issue, on every shipped world (and any added to the folder) and on generated
    ones: the swept reference's path from the start, and from a spread of other robots, carried with
    the moves as planned, touches no true obstacle."""
    world = World(parse_scenario(data()))
    scn = world.scenario
    ref = swept_plan(world, scn.obj, scn.cost, scn.goal)
    routed = sorted({rid for rid, _ in ref.cost})
    starts = [scn.start, *routed[:: max(1, len(routed) // 6)]]
    paths = [p for p in (ref.path(s) for s in starts) if p]
    if name in NO_PATH or name in HAS_PATH or name.startswith(("fig11a_at", "generated")):
        assert bool(ref.path(scn.start)) is (name not in NO_PATH)
    for path in paths:
        carry = carry_block(swept_poses(world, path, ref.move, ref.heading), scn.obj, world)
        assert carry["collision_free"] is True and carry["min_clearance"] >= 0.0, (name, path[0])


@pytest.mark.slow
def test_the_paper_path_clips_a_corner_in_the_arena():
    # fig9's middle SM gap; the swept reference's path there is collision-free (the test above)
    assert paper_result(World(load_scenario("fig9_arena")))["carry"]["collision_free"] is False
