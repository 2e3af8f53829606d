"""The swept model's damped next hop (`planner.next_hop_every`, reading note 11): each heading bin keeps
its next hop as the paper model's node keeps its one. A better route waits until the kept one has been
kept next_hop_every rounds; a kept one that stops offering is dropped at once; and the swarm still
settles on the reference tree (the paper model's tests/test_planner_rule.py asserts the same of it).
tests/test_batch_swept.py holds the batch core to the scalar node with and without damping."""

from __future__ import annotations

import itertools
from dataclasses import replace
from functools import cache

import pytest
from test_swept_node import SWEPT, Swarm

from agent.core.swept.node import SweptMessage, SweptNode
from agent.core.swept.place import BINS, wire_scan
from agent.core.types import Mission, SensorReading
from agent.protocol.messages import cost_to_map
from deploy.launch.memory.lockstep import run_memory
from deploy.launch.memory.swept import SweptMemorySwarm
from sim_world.generated_worlds import generated_with_path
from sim_world.scenario import load_scenario, parse_scenario
from sim_world.world import World

WORSE, BETTER = 5.0, 0.1  # the neighbours' costs [cost units] at every bin


@cache
def _fig5() -> tuple[Mission, dict[int, SensorReading]]:
    scn = load_scenario("fig5_simple").with_model("swept")
    return scn.mission, World(scn).sense_all()


def _says(j: int, cost: float | None, readings: dict[int, SensorReading], round_no: int) -> SweptMessage:
    return SweptMessage(round_no, (cost,) * BINS, (3,) * BINS, 0, False, wire_scan(readings[j].scan))


def _run(
    node: SweptNode, reading: SensorReading, inboxes: list[dict[int, SweptMessage]]
) -> list[list[int | None]]:
    """The next robot of every bin, round by round."""
    out = []
    for r, inbox in enumerate(inboxes):
        report, _ = node.step(r, reading, inbox)
        out.append([None if n is None else n[0] for n in report.next])
    return out


def _case() -> tuple[Mission, SensorReading, int, int, int, list[int]]:
    """A robot i of fig5 and two neighbours a, b, and the bins whose route goes via a while a is the
    cheaper and via b at once when b becomes the cheaper (without damping)."""
    mission, readings = _fig5()
    for i, reading in sorted(readings.items()):
        ids = [nb.id for nb in reading.neighbors if nb.id != mission.goal]
        for a, b in itertools.pairwise(ids):
            first = {a: _says(a, WORSE, readings, 0), b: _says(b, 2 * WORSE, readings, 0)}
            then = {a: first[a], b: _says(b, BETTER, readings, 1)}
            undamped = _run(SweptNode(i, mission), reading, [first, then])
            bins = [h for h in range(BINS) if undamped[0][h] == a and undamped[1][h] == b]
            if len(bins) >= 2:
                return mission, reading, i, a, b, bins
    raise AssertionError("no robot of fig5 with two neighbours offering the same bins")


def test_a_better_route_waits_until_the_kept_one_has_been_kept_next_hop_every_rounds() -> None:
    mission, reading, i, a, b, bins = _case()
    _, readings = _fig5()
    first = {a: _says(a, WORSE, readings, 0), b: _says(b, 2 * WORSE, readings, 0)}
    then = {a: first[a], b: _says(b, BETTER, readings, 1)}
    got = _run(SweptNode(i, replace(mission, next_hop_every=3)), reading, [first, then, then, then, then])
    for h in bins:
        # kept in rounds 0, 1 and 2 (three rounds), then the better route, which is kept in turn
        assert [got[r][h] for r in range(5)] == [a, a, a, b, b], h


def test_a_kept_next_hop_that_stops_offering_is_dropped_at_once() -> None:
    mission, reading, i, a, b, bins = _case()
    _, readings = _fig5()
    first = {a: _says(a, WORSE, readings, 0), b: _says(b, 2 * WORSE, readings, 0)}
    then = {a: first[a], b: _says(b, BETTER, readings, 1)}
    gone = {a: _says(a, None, readings, 2), b: then[b]}
    got = _run(SweptNode(i, replace(mission, next_hop_every=3)), reading, [first, then, gone])
    for h in bins:
        assert [got[r][h] for r in range(3)] == [a, a, b], h  # round 2: a withdrew, b at once


@pytest.mark.parametrize("name", ["fig6_complex", "fig8_doors"])
def test_a_damped_swept_swarm_still_settles_on_the_reference_tree(name: str) -> None:
    """It only delays a switch (reading note 11): the settled tree is the reference's, also after
    fig8's doors close."""
    doc = load_scenario(name).with_model("swept").to_json() | {"planner": {"next_hop_every": 3}}
    scn = parse_scenario(doc)
    assert scn.mission.next_hop_every == 3
    world = World(scn)
    out = run_memory(world, scn.mission, events=scn.events)
    assert out.converged and out.reference is not None and out.mismatches == []
    assert all(e.get("fired_round") is not None for e in out.events)


def test_the_memory_runner_damps_as_a_loop_of_swept_nodes_round_by_round() -> None:
    """The runner's batch core (as tests/test_run_swept.py checks undamped), on a world where the
    damping holds routes back for a few rounds of the first wave."""
    scn = parse_scenario(generated_with_path(60, 3) | {"cost": cost_to_map(SWEPT)})
    mission = replace(scn.mission, next_hop_every=3)
    swarm, loop, undamped = (
        SweptMemorySwarm(World(scn), mission),
        Swarm(World(scn), mission),
        Swarm(World(scn), scn.mission),
    )
    held_back = 0
    for r in range(20):
        swarm.step()
        loop.run(1)
        undamped.run(1)
        assert swarm.reports == loop.reports, f"round {r}"
        held_back += loop.reports != undamped.reports
    assert held_back and loop.reports == undamped.reports  # it held some back, and settled alike
