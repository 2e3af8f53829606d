"""A neighbour's class and theta_d witnessed by a robot's own readings (agent/core/paper/witness.py):
never an honest claim refuted, on random worlds (with scans, noisy ones too) and the shipped ones; a
U robot's claim of S refuted by the neighbours that see its wall, in the node, the batch core and the
runtimes' counts; and how far that goes on fig8_doors' attack (docs/security.md, "Class and theta_d
witnessed")."""

from __future__ import annotations

import dataclasses
import math

import hypothesis.strategies as st
from hypothesis import given, settings
from worlds import random_scenario

from agent.core.classify import classify, theta_d
from agent.core.paper.node import BellmanFordNode
from agent.core.paper.witness import Seen, hits, refutes, refutes_theta, seen
from agent.core.types import NeighborObs, ObjectSpec, SafetyClass, SensorReading
from sim_world.scenario import Scenario, load_scenario, parse_scenario
from sim_world.sensing import Scan, default_scan
from sim_world.world import World

SHIPPED = ("fig5_simple", "fig6_complex", "fig8_doors", "fig9_arena", "fig9b_wall_openings",
           "fig9c_slotted_block", "fig11a_rotation_penalty", "fig11b_rotation_collision")  # fmt: skip


def with_scan(scn: Scenario, scan: Scan | None = None) -> Scenario:
    """The scenario with a range scan (the default one unless given): the paper's tree is the same."""
    return dataclasses.replace(scn, scan=scan or default_scan(scn.comm_range, scn.obj))


def honest_refutations(world: World) -> list[tuple[int, int, str]]:
    """(u, v, what) where u's readings refute v's true class or its true theta_d."""
    readings, obj = world.sense_all(), world.scenario.obj
    out = []
    for u, r in readings.items():
        points = hits(r)
        for nb in r.neighbors:
            w = seen(r, nb, points)
            theirs = readings[nb.id]
            true = classify(theirs.obstacle_range, obj)
            if refutes(true, w, obj):
                out.append((u, nb.id, "class"))
            elif true is SafetyClass.SM:
                theta = theta_d(theirs.obstacle_bearing) + nb.rel_heading
                if refutes_theta(theta, w, obj):
                    out.append((u, nb.id, "theta"))
    return out


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    n=st.integers(5, 80),
    length=st.floats(0.2, 1.2),
    width=st.floats(0.05, 0.2),
    door=st.booleans(),
    beams=st.sampled_from([0, 7, 90]),
    noise=st.sampled_from([0.0, 0.004, 0.03]),
)
def test_an_honest_claim_is_never_refuted_on_random_worlds(
    seed, n, length, width, door, beams, noise
) -> None:
    data = random_scenario(seed, n, 1.0, 0.5, "euclidean", door)
    data["object"] = {"length": length, "width": width}
    if beams:
        data["sensing"] = {"scan": {"beams": beams, "max_range": 1.2, "noise": noise, "seed": seed}}
    assert honest_refutations(World(parse_scenario(data))) == []


def test_an_honest_claim_is_never_refuted_on_the_shipped_worlds() -> None:
    for name in SHIPPED:
        scn = load_scenario(name)
        assert honest_refutations(World(scn)) == [], name
        assert honest_refutations(World(with_scan(scn))) == [], f"{name} with the default scan"


OBJ = ObjectSpec(length=0.8, width=0.3)  # S from 0.427 m, SM from 0.15 m


def test_the_bounds_and_what_they_refute() -> None:
    wall_ahead = SensorReading((), 0.3, 0.0)  # our nearest point at (0.3, 0)
    beside = NeighborObs(1, 0.4, math.pi / 2, 0.0)  # at (0, 0.4): 0.5 m from that point
    behind = NeighborObs(2, 0.35, 0.0, 0.0)  # at (0.35, 0): 0.05 m past it
    at_beside = seen(wall_ahead, beside, hits(wall_ahead))
    assert 0.5 < at_beside.upper < 0.5 + 2e-6  # the slack: a micrometre and float rounding
    assert not refutes(SafetyClass.S, at_beside, OBJ)
    at_behind = seen(wall_ahead, behind, hits(wall_ahead))
    assert refutes(SafetyClass.S, at_behind, OBJ) and refutes(SafetyClass.SM, at_behind, OBJ)
    assert not refutes(SafetyClass.U, at_behind, OBJ)
    blind = SensorReading((), math.inf, 0.0)
    assert seen(blind, behind, hits(blind)) == Seen(0.35, 0.0, math.inf, -math.inf, -math.inf)
    # far from everything: a neighbour 0.1 m away has at least 1.9 m of room, so it is not SM
    open_space = SensorReading((), 2.0, 0.0)
    near = seen(open_space, NeighborObs(3, 0.1, 0.0, 0.0), hits(open_space))
    assert refutes(SafetyClass.SM, near, OBJ) and not refutes(SafetyClass.S, near, OBJ)


def test_a_scan_hit_bounds_a_neighbours_class_within_its_noise() -> None:
    # nearest point far behind; beam 0 of 4 (bearing 0) hit at 0.5 m: 0.1 m from a neighbour at (0.4, 0)
    reading = SensorReading((), 2.0, math.pi, (0.5, 1.0, 1.0, 1.0), 1.0, 0.01)
    nb = NeighborObs(1, 0.4, 0.0, 0.0)
    w = seen(reading, nb, hits(reading))
    assert 0.13 < w.upper < 0.13 + 2e-6  # 0.1 m and three sigma of the beam's noise
    assert refutes(SafetyClass.S, w, OBJ)


def test_a_theta_d_whose_normal_runs_through_our_free_disk_is_refuted() -> None:
    # We are 0.5 m from a wall below us (y = -0.5); the neighbour sits 0.3 m below us, 0.2 m from it:
    # SM, its nearest point straight down, theta_d along the wall (0 in our frame, headings equal).
    reading = SensorReading((), 0.5, -math.pi / 2)
    nb = NeighborObs(1, 0.3, -math.pi / 2, 0.0)
    w = seen(reading, nb, hits(reading))
    assert not refutes(SafetyClass.SM, w, OBJ)
    assert not refutes_theta(0.0, w, OBJ)  # the truth: the normal runs down to the wall
    assert refutes_theta(math.pi / 2, w, OBJ)  # a normal along the wall stays inside our free disk
    assert not refutes_theta(
        math.pi / 2, seen(SensorReading((), 0.2, -math.pi / 2), nb, ()), OBJ
    )  # too small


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


def _witnesses(world: World, v: int) -> set[int]:
    readings, obj = world.sense_all(), world.scenario.obj
    return {u for u, r in readings.items() for nb in r.neighbors
            if nb.id == v and refutes(SafetyClass.S, seen(r, nb, hits(r)), obj)}  # fmt: skip


def test_a_u_robots_claim_of_s_is_refuted_by_the_neighbours_that_see_its_wall_and_counted() -> None:
    """fig8_doors' robot 31, 0.064 m from a wall, claims S (the attack of issue 26). Without a scan one
    neighbour's nearest point refutes it; with the default scan every one of its five neighbours does,
    every round, and none routes through it."""
    scn = load_scenario("fig8_doors")
    for world, count in ((World(scn), 1), (World(with_scan(scn)), 5)):
        witnesses = _witnesses(world, 31)
        assert len(witnesses) == count
        reports, nodes = _lockstep(world, liar=31)
        assert {u for u, n in nodes.items() if n.refuted} == witnesses
        assert all(reports[u].next_hop != 31 for u in witnesses)
        _, honest_nodes = _lockstep(world, liar=None)
        assert not any(n.refuted or n.theta_refuted for n in honest_nodes.values())


def test_points_beyond_reach_change_no_decision() -> None:
    """The node skips scan hits more than MaxDim/2 farther than the neighbour: every class and theta_d
    it refutes is what the full bound refutes (here each true class, and theta_d a quarter turn off)."""
    for name in ("fig6_complex", "fig11b_rotation_collision"):
        world = World(with_scan(load_scenario(name)))
        readings, obj = world.sense_all(), world.scenario.obj
        for r in readings.values():
            points = hits(r)
            for nb in r.neighbors:
                full, cut = seen(r, nb, points), seen(r, nb, points, obj.max_dim / 2.0)
                for cls in SafetyClass:
                    assert refutes(cls, full, obj) == refutes(cls, cut, obj)
                theirs = readings[nb.id]
                off = theta_d(theirs.obstacle_bearing) + math.pi / 2 + nb.rel_heading
                assert refutes_theta(off, full, obj) == refutes_theta(off, cut, obj)
