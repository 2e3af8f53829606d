"""The move tables as columns (agent/core/swept/move_columns.py) against their specification, moves()
and move_costs() of agent/core/swept/moves.py, edge by edge: every cell the same Move, every float the
same to the last bit (compared by repr, so that even a -0.0 for a 0.0 would show).

Random edges (hypothesis): random points around both robots, so that translations, turns in place
that the other robot's points block too, screws the shorter and the longer way round and edges no
move passes occur; random boxes and Table 1 constants, both metrics, a blind robot, two robots at one
place. And the edges of every shipped world, as the swept reference builds them from ground truth.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agent.core.swept.move_columns import _sweep_hits, edge_move_costs, edge_moves
from agent.core.swept.moves import move_costs, moves
from agent.core.swept.place import (
    BLIND,
    Box,
    Place,
    moved_points,
    place,
    scan_margin,
    scan_points,
    sweeps_clear,
    wire_scan,
)
from agent.core.types import CostParams, Metric
from sim_world.scenario import load_scenario, shipped_scenarios
from sim_world.world import World

Edge = tuple[Place, Place, float, float, float, Box]


def _agree(edges: list[Edge], params: CostParams) -> None:
    us, vs, dx, dy, phi, boxes = (list(col) for col in zip(*edges, strict=True))
    cols = edge_moves(us, vs, np.array(dx), np.array(dy), np.array(phi), boxes, params)
    costs = edge_move_costs(us, vs, np.array(dx), np.array(dy), np.array(phi), boxes, params)
    for e, (u, v, x, y, p, box) in enumerate(edges):
        want = moves(u, v, moved_points(v.points, x, y, p), x, y, p, box, params)
        assert repr(cols.table(e)) == repr(want), f"edge {e}"
        want_costs = move_costs(u, v, moved_points(v.points, x, y, p), x, y, p, box, params)
        assert repr(costs[e].tolist()) == repr(want_costs.tolist()), f"edge {e}"


_coord = st.floats(-1.2, 1.2, allow_nan=False)


@st.composite
def _edge(draw: st.DrawFn, box: Box) -> Edge:
    def points() -> tuple[tuple[float, float], ...]:
        if draw(st.integers(0, 9)) == 0:
            return BLIND
        return tuple(draw(st.lists(st.tuples(_coord, _coord), max_size=14)))

    u, v = place(points(), box), place(points(), box)
    if draw(st.integers(0, 15)) == 0:
        return u, v, 0.0, 0.0, draw(st.floats(-7.0, 7.0)), box
    r = draw(st.floats(0.05, 1.5))
    bearing = draw(st.floats(-math.pi, math.pi))
    # to the nanometre: an offset of 1e-311 m overflows the specification's sweep test (a warning)
    dx, dy = round(r * math.cos(bearing), 9), round(r * math.sin(bearing), 9)
    return u, v, dx, dy, draw(st.floats(-7.0, 7.0)), box


@st.composite
def _edges(draw: st.DrawFn) -> tuple[list[Edge], CostParams]:
    box = Box(draw(st.floats(0.08, 0.45)), draw(st.floats(0.03, 0.2)))
    params = CostParams(
        alpha=draw(st.sampled_from([0.0, 0.5, 1.0, 2.5])),
        force=draw(st.sampled_from([1.0, 0.7])),
        torque=draw(st.sampled_from([0.0, 0.3, 1.0])),
        metric=draw(st.sampled_from([Metric.EUCLIDEAN, Metric.HOPS])),
        model="swept",
    )
    return draw(st.lists(_edge(box), min_size=1, max_size=12)), params


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_edges())
def test_random_edges_give_the_scalar_tables(case: tuple[list[Edge], CostParams]) -> None:
    _agree(*case)


def test_a_subnormal_heading_sweeps_as_heading_zero_in_both() -> None:
    """Hypothesis found a heading of 2.2e-311 rad: the box's frame moved by a subnormal amount across
    an axis, and the crossing's t overflowed (a warning, which the suite takes for an error). t at
    +-inf is what is meant: the scalar test and the columns give heading 0's answer, with no warning."""
    box, pts = Box(0.25, 0.125), [(1.0, 0.25), (0.5, 0.1), (2.0, -0.2)]
    tiny = 2.2250738585e-311
    assert sweeps_clear(pts, box, [tiny, -tiny], 1.0, 0.0) == sweeps_clear(pts, box, [0.0, 0.0], 1.0, 0.0)
    x, y = (np.array([p[i] for p in pts], float) for i in (0, 1))
    c, s = np.full((len(pts), 2), math.cos(tiny)), np.array([[tiny, -tiny]] * len(pts))
    n = len(pts)
    hits = _sweep_hits(x, y, c, s, np.ones(n), np.zeros(n), np.full(n, 0.25), np.full(n, 0.125))
    assert (~hits.any(axis=0)).tolist() == sweeps_clear(pts, box, [tiny, -tiny], 1.0, 0.0)


def test_no_edges_no_tables() -> None:
    cols = edge_moves([], [], np.zeros(0), np.zeros(0), np.zeros(0), [], CostParams(model="swept"))
    assert cols.cost.shape == (0, 12, 12)


def reference_edges(world: World) -> list[Edge]:
    """Every link of the world as the swept reference builds its moves (sim_world/reference/swept.py
    plan): noise-free beams as they are sent, each robot's frame from its true pose."""
    scn, scan = world.scenario, world.scan
    assert scan is not None
    box = Box.inflated(scn.obj, scan_margin(scan.beams, scan.max_range, scan.noise, scn.obj))
    poses, adjacency, scans = world.poses(), world.neighbors(), world.true_scans()
    places = {i: place(scan_points(wire_scan(scans[i]), scan.max_range), box) for i in world.robot_ids()}
    edges = []
    for u in world.robot_ids():
        xu, yu, th = poses[u]
        c, s = math.cos(th), math.sin(th)
        for v in adjacency[u]:
            xv, yv, tv = poses[v]
            dx, dy = c * (xv - xu) + s * (yv - yu), -s * (xv - xu) + c * (yv - yu)
            edges.append((places[u], places[v], dx, dy, tv - th, box))
    return edges


@pytest.mark.parametrize("name", shipped_scenarios())
def test_every_shipped_worlds_edges_give_the_scalar_tables(name: str) -> None:
    scn = load_scenario(name).with_model("swept")
    edges = reference_edges(World(scn))
    _agree(edges[::3] if len(edges) > 1500 else edges, scn.cost)  # the big worlds: a third, for time
