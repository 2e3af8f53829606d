"""The swept reference as columns (sim_world/reference/columns/swept.py plan_columns) against its
specification, sim_world/reference/swept.py plan: the same SweptReference (robots, every (robot, bin)
cost to the last bit, hops, next states, every move table, hop depth) on every shipped world, under
other Table 1 constants (alpha 0: zero-cost moves; the hop metric: ties everywhere), from noisy scans,
with robots removed, and with a goal where the object fits nowhere."""

from __future__ import annotations

import dataclasses
import itertools

import pytest

from agent.core.swept.place import BINS
from agent.core.types import CostParams, Metric
from sim_world.generated_worlds import generated_with_path
from sim_world.reference.columns.swept import path_moves, plan_columns
from sim_world.reference.swept import SweptReference, SweptTruth, plan
from sim_world.scenario import Scenario, load_scenario, parse_scenario, shipped_scenarios
from sim_world.world import World

NOISY = {"sensing": {"scan": {"noise": 0.01, "seed": 7}}}


def _same(a: SweptReference, b: SweptReference) -> None:
    assert a.robots == b.robots
    assert repr(sorted(a.cost.items())) == repr(sorted(b.cost.items()))
    assert a.hops == b.hops
    assert a.next == b.next
    assert a.hop_depth == b.hop_depth
    assert list(a.moves) == list(b.moves)
    for link in a.moves:
        assert repr([list(r) for r in a.moves[link]]) == repr([list(r) for r in b.moves[link]]), link


def _check(scn: Scenario, *, sensed: bool = False) -> None:
    world = World(scn)
    want = plan(world, scn.obj, scn.cost, scn.goal, sensed=sensed)
    got = plan_columns(world, scn.obj, scn.cost, scn.goal, sensed=sensed)
    _same(got, want)


# the two big worlds' scalar plans take half a minute here: slow (their edges' tables are checked in
# the fast tests/test_move_columns.py)
_BIG = {"fig5_simple", "fig6_complex"}


@pytest.mark.parametrize(
    "name", [pytest.param(n, marks=pytest.mark.slow) if n in _BIG else n for n in shipped_scenarios()]
)
def test_every_shipped_world(name: str) -> None:
    _check(load_scenario(name).with_model("swept"))


@pytest.mark.parametrize("name", ["fig8_doors", "fig11a_rotation_penalty", "fig9b_wall_openings"])
@pytest.mark.parametrize(
    "cost",
    [
        CostParams(alpha=0.0, force=1.0, torque=0.0, model="swept"),
        CostParams(alpha=2.0, force=0.7, torque=1.0, metric=Metric.HOPS, model="swept"),
    ],
)
def test_under_other_costs(name: str, cost: CostParams) -> None:
    _check(dataclasses.replace(load_scenario(name).with_model("swept"), cost=cost))


def test_a_generated_world_with_noise_from_what_the_robots_sensed() -> None:
    scn = parse_scenario(generated_with_path(150) | NOISY).with_model("swept")
    _check(scn, sensed=True)


def test_robots_removed_and_a_goal_that_fits_nowhere() -> None:
    scn = load_scenario("fig9b_wall_openings").with_model("swept")
    world = World(scn)
    ref = plan(world, scn.obj, scn.cost, scn.goal)
    for i in sorted(ref.robots)[1::5]:
        if i != scn.goal:
            world.remove_robot(i)
    blocked = next(i for i, r in ref.robots.items() if not r.place.fitting and i in world.robot_ids())
    for goal in (scn.goal, blocked):
        _same(plan_columns(world, scn.obj, scn.cost, goal), plan(world, scn.obj, scn.cost, goal))


@pytest.mark.parametrize(
    "name", ["fig11a_rotation_penalty", "fig8_doors", "fig9_arena", "fig9c_slotted_block"]
)
def test_a_paths_moves_alone_are_the_references(name: str) -> None:
    """The carry check's moves without a reference (path_moves: the path's robots and links alone) are
    the whole reference's, along its own path and along one through links the world has not."""
    scn = load_scenario(name).with_model("swept")
    world = World(scn)
    ref = plan_columns(world, scn.obj, scn.cost, scn.goal)
    path = ref.path(scn.start)
    assert len(path) > 2
    # a bin turned at one robot, then jumps between robots that may not be neighbours
    odd = [*path[:2], (path[1][0], (path[1][1] + 1) % BINS), (path[-1][0], 0), path[0]]
    for states in (path, odd):
        got = path_moves(world, scn.obj, scn.cost, states)
        for a, b in itertools.pairwise(states):
            assert repr(got.move(a, b)) == repr(ref.move(a, b)), (a, b)
            assert repr(got.heading(a)) == repr(ref.heading(a))
        truth = SweptTruth()
        assert repr(truth.carry(world, [], states, None)) == repr(truth.carry(world, [], states, ref))
