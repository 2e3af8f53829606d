"""SweptNode in lock step against the swept reference (sim_world/reference/swept.py), on generated and
shipped worlds, and the feasibility rule after the world changes."""

from __future__ import annotations

import itertools
import math
import random
from collections.abc import Mapping
from typing import Any

import pytest

from agent.core.paper.node import BellmanFordNode
from agent.core.routes import Feasibility
from agent.core.swept.node import SweptMessage, SweptNode, SweptReport
from agent.core.swept.place import BINS
from agent.core.types import CostParams, Metric, Mission, SensorReading, StateMessage
from agent.protocol.messages import cost_to_map
from sim_world.generated_worlds import generated_with_path
from sim_world.reference.paper import plan as paper_plan
from sim_world.reference.swept import SweptReference, plan
from sim_world.scenario import Scenario, load_scenario, parse_scenario
from sim_world.world import World
from tests.worlds import random_scenario


def swept_world(data: dict[str, Any], cost: CostParams) -> tuple[Scenario, World]:
    """The scenario with cost `cost` (model swept): it gets the default scan, which the world casts."""
    scn = parse_scenario(data | {"cost": cost_to_map(cost)})
    assert scn.scan is not None
    return scn, World(scn)


def shipped(name: str) -> dict[str, Any]:
    return load_scenario(name).to_json()


def swept_of(cost: CostParams) -> CostParams:
    return CostParams(cost.alpha, cost.force, cost.torque, cost.metric, "swept")


class Swarm:
    """SweptNodes stepped in lock step: every robot hears its neighbours' messages of the round before."""

    def __init__(self, world: World, mission: Mission) -> None:
        self.world, self.mission = world, mission
        self.nodes = {i: SweptNode(i, mission) for i in world.robot_ids()}
        self.messages: dict[int, SweptMessage] = {}
        self.reports: dict[int, SweptReport] = {}
        self.round = 0
        self.sense()

    def sense(self) -> None:
        self.readings = self.world.sense_all()
        for i in list(self.nodes):
            if i not in self.readings:
                del self.nodes[i]
                self.messages.pop(i, None)
                self.reports.pop(i, None)

    def run(self, rounds: int) -> None:
        for _ in range(rounds):
            told = {}
            for i, node in self.nodes.items():
                self.reports[i], told[i] = node.step(self.round, self.readings[i], self.messages)
            self.messages = told
            self.round += 1


def reference_of(world: World, mission: Mission) -> SweptReference:
    return plan(world, mission.obj, mission.cost, mission.goal)


def differences(swarm: Swarm, ref: SweptReference) -> list[str]:
    problems = []
    for i, rep in swarm.reports.items():
        for k in range(BINS):
            got, want = rep.costs[k], ref.cost.get((i, k))
            if (got is None) != (want is None) or (
                got is not None
                and want is not None
                and not math.isclose(got, want, rel_tol=1e-6, abs_tol=1e-9)
            ):
                problems.append(f"({i}, {k}): cost {got}, reference {want}")
            elif got is not None and not ref.argmin_ok((i, k), rep.next[k]):
                problems.append(
                    f"({i}, {k}): next {rep.next[k]} is not optimal, reference {ref.next[(i, k)]}"
                )
        if rep.cls is not ref.robots[i].cls:
            problems.append(f"{i}: class {rep.cls}, reference {ref.robots[i].cls}")
    return problems


def check_equal(world: World, mission: Mission) -> tuple[Swarm, SweptReference]:
    ref = reference_of(world, mission)
    swarm = Swarm(world, mission)
    swarm.run(ref.hop_depth + 2 + 1)  # round 0 has an empty inbox
    assert differences(swarm, ref) == []
    assert ref.cost, "nothing planned: the test would prove nothing"
    return swarm, ref


SWEPT = CostParams(alpha=2.0, torque=1.0, model="swept")


@pytest.mark.slow
@pytest.mark.parametrize(
    ("seed", "cost"),
    [
        (1, SWEPT),
        (2, CostParams(alpha=1.0, model="swept")),
        (3, CostParams(alpha=3.0, torque=0.5, metric=Metric.HOPS, model="swept")),
    ],
)
def test_lock_step_equals_the_reference_on_generated_worlds(seed: int, cost: CostParams) -> None:
    scn, world = swept_world(generated_with_path(60, seed), cost)
    _, ref = check_equal(world, scn.mission)
    path = ref.path(scn.start)
    assert path and path[-1][0] == scn.goal
    assert all(ref.move(a, b) is not None for a, b in itertools.pairwise(path))


@pytest.mark.slow
@pytest.mark.parametrize(
    "name", ["fig11a_rotation_penalty", "fig11b_rotation_collision", "fig8_doors", "fig9_arena"]
)
def test_lock_step_equals_the_reference_on_shipped_worlds(name: str) -> None:
    scn, world = swept_world(shipped(name), swept_of(load_scenario(name).cost))
    check_equal(world, scn.mission)


@pytest.mark.slow
def test_fig11b_has_no_swept_path_round_the_narrow_corner() -> None:
    # A 0.8 x 0.3 box cannot turn an L of two 0.4 m corridors (issue 14): the paper plans through it.
    paper = load_scenario("fig11b_rotation_collision")
    scn, world = swept_world(paper.to_json(), swept_of(paper.cost))
    ref = reference_of(world, scn.mission)
    assert paper_plan(world, paper.obj, paper.cost, scn.goal).robots[scn.start].cost is not None
    assert ref.path(scn.start) == []


@pytest.mark.slow
def test_after_a_door_closes_the_tree_follows_the_new_reference() -> None:
    scn, world = swept_world(shipped("fig8_doors"), CostParams(alpha=2.0, model="swept"))
    mission = scn.mission
    swarm, ref = check_equal(world, mission)
    for name in world.door_names():
        world.set_door(name, not world.door_closed(name))
    swarm.sense()
    after = reference_of(world, mission)
    assert after.cost != ref.cost  # the doors matter, or this would test nothing
    swarm.run(3 * (max(after.hop_depth, ref.hop_depth) + 2))
    assert differences(swarm, after) == []


@pytest.mark.slow
def test_after_robots_leave_the_tree_follows_the_new_reference() -> None:
    scn, world = swept_world(generated_with_path(60, 1), SWEPT)
    mission = scn.mission
    swarm, ref = check_equal(world, mission)
    path = ref.path(scn.start)
    for robot, _ in path[1:-1]:  # the whole planned path but its ends leaves
        world.remove_robot(robot)
    swarm.sense()
    after = reference_of(world, mission)
    swarm.run(3 * (max(after.hop_depth, ref.hop_depth) + 2))
    assert differences(swarm, after) == []
    settled = [r.seq for r in swarm.reports.values()]
    swarm.run(5)
    assert [r.seq for r in swarm.reports.values()] == settled  # no request keeps the goal counting


def test_lock_step_equals_the_reference_in_a_small_world() -> None:
    scn, world = swept_world(generated_with_path(24, 4), SWEPT)
    swarm, ref = check_equal(world, scn.mission)
    start = swarm.reports[scn.start].node_report()  # the best bin, as the paper's report shows one
    first = ref.path(scn.start)
    best = swarm.reports[scn.start].next[first[0][1]]
    assert start.cost == pytest.approx(ref.cost[first[0]]) and best is not None and start.next_hop == best[0]


def test_the_paper_model_is_unchanged() -> None:
    scn = parse_scenario(generated_with_path(60, 1))
    world = World(scn)
    mission = Mission(scn.obj, scn.cost, scn.goal)
    assert scn.cost.model == "paper"
    ref = paper_plan(world, scn.obj, scn.cost, scn.goal)
    nodes = {i: BellmanFordNode(i, mission) for i in world.robot_ids()}
    readings: Mapping[int, SensorReading] = world.sense_all()
    inbox: dict[int, StateMessage] = {}
    for rnd in range(ref.hop_depth + 3):
        out = {i: n.step(rnd, readings[i], inbox) for i, n in nodes.items()}
        inbox = {i: m for i, (_, m) in out.items()}
    for i, (rep, _) in out.items():
        want = ref.robots[i].cost
        assert (rep.cost is None) == (want is None)
        assert rep.cost is None or want is None or math.isclose(rep.cost, want, rel_tol=1e-9)


def test_an_fd_from_a_seq_the_goal_never_issued_washes_out() -> None:
    """As in the paper model (tests/test_stabilization.py): a robot's FDs all of a seq the goal never
    issued block nothing for good. Nothing it hears is of that seq, so nothing is refused; it asks
    because no neighbour says a route under a seq that new, and the goal jumps past it."""
    scn, world = swept_world(generated_with_path(24, 4), SWEPT)
    swarm, ref = check_equal(world, scn.mission)
    (robot, _), *_ = ref.path(scn.start)
    node = swarm.nodes[robot]
    node.fd = [Feasibility(swarm.nodes[scn.goal].seq + 5, 0.0, 0)] * BINS
    swarm.run(6 * (ref.hop_depth + 2))
    assert differences(swarm, ref) == []


@pytest.mark.parametrize("seed", [0, 4])
def test_scrambled_seqs_and_fds_wash_out(seed: int) -> None:
    """A third of the robots with arbitrary seqs and per-bin FDs (of seqs up to 8, the goal's at 0):
    the swarm ends on the reference tree (neither world did while only refused offers asked)."""
    rng = random.Random(seed)
    scn = parse_scenario(random_scenario(seed, 40, 1.0, 0.3, "euclidean", False)).with_model("swept")
    world = World(scn)
    swarm = Swarm(world, scn.mission)
    ref = reference_of(world, scn.mission)
    swarm.run(ref.hop_depth + 3)
    assert differences(swarm, ref) == []
    for node in swarm.nodes.values():
        if rng.random() < 0.3:
            node.seq = rng.randint(0, 8)
            node.fd = [
                None
                if rng.random() < 0.4
                else Feasibility(rng.randint(0, 8), rng.uniform(0, 8), rng.randint(0, 20))
                for _ in range(BINS)
            ]
    swarm.run(200)
    assert differences(swarm, ref) == []
