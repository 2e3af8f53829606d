"""The continuous-space psi reference: shortest path of the MinDim/2 disk, checked on hand-made worlds."""

from __future__ import annotations

import math

import pytest

from sim_world.continuous import continuous_shortest_path, free_space
from sim_world.scenario import parse_scenario

RHO = 0.2  # [m] MinDim/2 of the 0.8 x 0.4 object below


def rect(x0, y0, x1, y1):
    return [[x0, y0], [x1, y0], [x1, y1], [x0, y1]]


def world(obstacles=(), doors=(), bounds=(0, 0, 10, 10)):
    return parse_scenario(
        {
            "name": "hand",
            "bounds": list(bounds),
            "obstacles": [rect(*o) for o in obstacles],
            "doors": list(doors),
            "object": {"length": 0.8, "width": 0.4},
            "comm_range": 1.0,
            "robots": [[1, 1, 0]],
            "goal": 0,
            "start": 0,
        }
    )


def over_wall_length(start, goal, left, right, top, r):
    """Analytic shortest path over a vertical wall [left, right] x (-inf, top] grown by r.

    Tangent from start to the circle about the top-left corner, arc to its top, straight across the
    grown top, arc down the circle about the top-right corner, tangent to goal.
    """

    def side(p, c, toward_up_ccw):
        dx, dy = p[0] - c[0], p[1] - c[1]
        d = math.hypot(dx, dy)
        ang = math.atan2(dy, dx) % (2 * math.pi)  # direction centre -> point, in [0, 2 pi)
        if toward_up_ccw:  # left circle: from the tangent point clockwise up to pi/2
            phi = ang - math.acos(r / d) - math.pi / 2
        else:  # right circle, mirror image
            ang = (math.pi - ang) % (2 * math.pi)
            phi = ang - math.acos(r / d) - math.pi / 2
        return math.sqrt(d * d - r * r) + r * phi

    return side(start, (left, top), True) + (right - left) + side(goal, (right, top), False)


def test_open_arena_is_the_straight_line():
    found = continuous_shortest_path(world(), (1.0, 2.0), (7.0, 9.0))
    assert found is not None
    assert found.length == pytest.approx(math.hypot(6.0, 7.0), rel=1e-12)
    assert found.points == ((1.0, 2.0), (7.0, 9.0))


def test_path_over_a_wall_matches_the_analytic_length():
    # the wall reaches below the arena, so the only way is over its top; walls are far away
    scn = world(obstacles=[(4.9, -1.0, 5.1, 6.0)])
    start, goal = (2.0, 2.0), (8.0, 3.0)
    expect = over_wall_length(start, goal, 4.9, 5.1, 6.0, RHO)
    coarse = continuous_shortest_path(scn, start, goal)
    fine = continuous_shortest_path(scn, start, goal, quad_segs=128)
    assert coarse is not None and fine is not None
    # chords of the rounded corners lie inside the true arcs: a hair shorter, converging from below
    assert expect - 2e-3 < coarse.length <= expect + 1e-9
    assert abs(fine.length - expect) < 2e-5
    # it bends only near the two grown corners
    for x, y in coarse.points[1:-1]:
        assert 4.9 - RHO - 1e-6 <= x <= 5.1 + RHO + 1e-6 and 6.0 - 1e-6 <= y <= 6.0 + RHO + 1e-6


def test_a_gap_narrower_than_min_dim_is_closed_and_a_wider_one_open():
    # a wall across the arena at x = 5 with one gap between y0 and y1
    def split(gap):
        lo, hi = 5.0 - gap / 2, 5.0 + gap / 2
        return world(obstacles=[(4.9, -1, 5.1, lo), (4.9, hi, 5.1, 11)])

    start, goal = (2.0, 5.0), (8.0, 5.0)
    assert continuous_shortest_path(split(0.39), start, goal) is None  # the 0.4 m disk does not fit
    found = continuous_shortest_path(split(0.41), start, goal)
    assert found is not None and found.length == pytest.approx(6.0, abs=1e-9)  # straight through


def test_closed_doors_block_and_open_doors_do_not():
    door = {"name": "d", "polygon": rect(4.9, 4.0, 5.1, 6.0), "closed": True}
    scn = world(obstacles=[(4.9, -1, 5.1, 4.0), (4.9, 6.0, 5.1, 11)], doors=[door])
    start, goal = (2.0, 5.0), (8.0, 5.0)
    assert continuous_shortest_path(scn, start, goal) is None
    opened = continuous_shortest_path(scn, start, goal, door_closed={"d": False})
    assert opened is not None and opened.length == pytest.approx(6.0, abs=1e-9)


def test_walls_shrink_by_the_radius_and_ends_must_fit():
    scn = world()
    free = free_space(scn)
    assert free.bounds == pytest.approx((RHO, RHO, 10 - RHO, 10 - RHO))
    assert continuous_shortest_path(scn, (0.1, 5.0), (5.0, 5.0)) is None  # start too close to a wall
    blocked = world(obstacles=[(4.0, 4.0, 6.0, 6.0)])
    assert continuous_shortest_path(blocked, (5.0, 6.1), (1.0, 1.0)) is None  # start too close to a box
