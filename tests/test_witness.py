"""A neighbour's class witnessed by a robot's own reading (agent/core/paper/witness.py): never an
honest claim refuted, on random worlds and the shipped ones; a U robot's claim of S refuted by the
neighbours whose nearest obstacle point lies near it, in the node, the batch core and the runtimes'
counts; and how far that goes on fig8_doors' attack (docs/security.md, "Class witnessed")."""

from __future__ import annotations

import math

import hypothesis.strategies as st
from hypothesis import given, settings
from worlds import random_scenario

from agent.core.classify import classify
from agent.core.paper.node import BellmanFordNode
from agent.core.paper.witness import bound, refutes
from agent.core.types import NeighborObs, ObjectSpec, SafetyClass, SensorReading
from sim_world.scenario import load_scenario, parse_scenario
from sim_world.world import World

SHIPPED = ("fig5_simple", "fig6_complex", "fig8_doors", "fig9_arena", "fig9b_wall_openings",
           "fig9c_slotted_block", "fig11a_rotation_penalty", "fig11b_rotation_collision")  # fmt: skip


def _honest_refutations(world: World) -> list[tuple[int, int]]:
    """(u, v) where u's reading refutes v's true class."""
    readings, obj = world.sense_all(), world.scenario.obj
    out = []
    for u, r in readings.items():
        for nb in r.neighbors:
            true = classify(readings[nb.id].obstacle_range, obj)
            if refutes(true, bound(r, nb), obj):
                out.append((u, nb.id))
    return out


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    n=st.integers(5, 80),
    length=st.floats(0.2, 1.2),
    width=st.floats(0.05, 0.2),
    door=st.booleans(),
)
def test_an_honest_class_is_never_refuted_on_random_worlds(seed, n, length, width, door) -> None:
    data = random_scenario(seed, n, 1.0, 0.5, "euclidean", door)
    data["object"] = {"length": length, "width": width}
    assert _honest_refutations(World(parse_scenario(data))) == []


def test_an_honest_class_is_never_refuted_on_the_shipped_worlds() -> None:
    for name in SHIPPED:
        assert _honest_refutations(World(load_scenario(name))) == [], name


def test_the_bound_and_what_it_refutes() -> None:
    obj = ObjectSpec(length=0.8, width=0.3)  # S from 0.4 m, SM from 0.15 m
    wall_ahead = SensorReading((), 0.3, 0.0)  # our nearest point at (0.3, 0)
    beside = NeighborObs(1, 0.4, math.pi / 2, 0.0)  # at (0, 0.4): 0.5 m from that point
    behind = NeighborObs(2, 0.35, 0.0, 0.0)  # at (0.35, 0): 0.05 m past it
    assert 0.5 < bound(wall_ahead, beside) < 0.5 + 2e-6  # the slack: a micrometre and float rounding
    assert not refutes(SafetyClass.S, bound(wall_ahead, beside), obj)
    assert refutes(SafetyClass.S, bound(wall_ahead, behind), obj)
    assert refutes(SafetyClass.SM, bound(wall_ahead, behind), obj)
    assert not refutes(SafetyClass.U, bound(wall_ahead, behind), obj)
    assert bound(SensorReading((), math.inf, 0.0), behind) == math.inf  # nothing sensed: nothing known


def _lockstep(world: World, liar: int | None, rounds: int = 300) -> tuple[dict, dict]:
    """Scalar nodes in lock step; robot `liar` claims S at its cheapest neighbour's cost. The reports
    and nodes of the last round."""
    scn, readings = world.scenario, world.sense_all()
    nodes = {i: BellmanFordNode(i, scn.mission) for i in readings}
    held: dict[int, dict] = {i: {} for i in readings}
    reports: dict = {}
    for rnd in range(rounds):
        said = {}
        for i, node in nodes.items():
            rep, msg = node.step(rnd, readings[i], held[i])
            offers = [(m.cost, j, m) for j, m in held[i].items() if m.cost is not None]
            if i == liar and offers:
                cost, j, m = min(offers, key=lambda o: (o[0], o[1]))
                msg = msg._replace(cls=SafetyClass.S, cost=cost, theta_d=None, hops=m.hops + 1, seq=m.seq)
                rep = rep._replace(cls=SafetyClass.S, cost=cost, next_hop=j)
            said[i], reports[i] = msg, rep
        held = {i: {nb.id: said[nb.id] for nb in r.neighbors} for i, r in readings.items()}
    return reports, nodes


def test_a_u_robots_claim_of_s_is_refuted_by_a_neighbour_that_sees_its_wall_and_counted() -> None:
    """fig8_doors' robot 31, 0.064 m from a wall, claims S (the attack of issue 26). Its neighbour
    whose nearest obstacle point lies within MaxDim/2 of it refuses the claim every round."""
    world = World(load_scenario("fig8_doors"))
    readings, obj = world.sense_all(), world.scenario.obj
    witnesses = {u for u, r in readings.items() for nb in r.neighbors
                 if nb.id == 31 and refutes(SafetyClass.S, bound(r, nb), obj)}  # fmt: skip
    assert witnesses
    reports, nodes = _lockstep(world, liar=31)
    assert {u for u, n in nodes.items() if n.refuted} == witnesses
    assert all(reports[u].next_hop != 31 for u in witnesses)
    _, honest_nodes = _lockstep(world, liar=None)
    assert not any(n.refuted for n in honest_nodes.values())
