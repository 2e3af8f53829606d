"""The swept model's geometry (agent/core/swept.py) against brute force, and its place in the cost map."""

from __future__ import annotations

import itertools
import math
import random

import pytest
import shapely
from shapely import affinity
from shapely.geometry import MultiPoint, Point, box

from agent.core.geometry import mod_pi
from agent.core.swept import (
    BINS,
    BLIND,
    HEADINGS,
    Box,
    Move,
    blocked_headings,
    fits,
    move_motion,
    moved_points,
    moves,
    place,
    point_blocks,
    rotation,
    scan_margin,
    scan_points,
    sweep_clear,
    swept_class,
    swept_theta_d,
)
from agent.core.types import CostParams, Metric, Mission, Model, ObjectSpec, SafetyClass
from agent.messages import FieldError, cost_from_map, cost_to_map, decode_mission, encode_mission

BOX = Box(0.45, 0.2)
SAMPLES = 1440  # headings tried over [0, pi) by the brute-force checks


def _inside(x: float, y: float, bx: Box, theta: float, slack: float = 0.0) -> bool:
    """Direct test: the box centred on the origin at heading theta holds (x, y), grown by slack."""
    c, s = math.cos(theta), math.sin(theta)
    return abs(c * x + s * y) <= bx.a + slack and abs(-s * x + c * y) <= bx.b + slack


def _shapely_box(bx: Box, theta: float, cx: float = 0.0, cy: float = 0.0) -> shapely.Geometry:
    return affinity.translate(affinity.rotate(box(-bx.a, -bx.b, bx.a, bx.b), theta, use_radians=True), cx, cy)


def _cloud(rng: random.Random, n: int, spread: float) -> list[tuple[float, float]]:
    return [(rng.uniform(-spread, spread), rng.uniform(-spread, spread)) for _ in range(n)]


def test_blocked_headings_match_brute_force() -> None:
    rng = random.Random(3)
    for _ in range(40):
        pts = _cloud(rng, rng.randint(1, 6), 0.7)
        blocked = blocked_headings(pts, BOX)
        for k in range(SAMPLES):
            theta = k * math.pi / SAMPLES
            hard = any(_inside(x, y, BOX, theta, -1e-9) for x, y in pts)
            soft = any(_inside(x, y, BOX, theta, 1e-9) for x, y in pts)
            if hard == soft:  # not within float noise of a boundary
                assert fits(blocked, theta) is not hard, (pts, theta)


def test_a_point_blocks_at_most_two_arcs_and_none_beyond_the_corner() -> None:
    assert point_blocks(0.1, 0.05, BOX) == [(0.0, math.pi)]  # inside the inner disk: every heading
    assert len(point_blocks(0.46, 0.0, BOX)) == 2
    assert point_blocks(0.3, 0.45, BOX) == []  # farther than the corner radius
    assert fits(blocked_headings([(0.3, 0.0)], BOX), math.pi / 2)  # across the box it fits
    assert not fits(blocked_headings([(0.3, 0.0)], BOX), 0.0)


def test_fit_means_no_point_in_the_box() -> None:
    rng = random.Random(5)
    for _ in range(60):
        pts = _cloud(rng, rng.randint(0, 10), 0.8)
        p = place(tuple(pts), BOX)
        for k in range(BINS):
            footprint = _shapely_box(BOX, HEADINGS[k])
            touched = bool(pts) and footprint.intersects(MultiPoint(pts))
            if k in p.fitting:
                assert not touched
            else:
                assert footprint.buffer(1e-9).intersects(MultiPoint(pts))


def _sampled_free(blocked: tuple[tuple[float, float], ...], start: float, turn: float) -> bool:
    n = max(2, int(abs(turn) / 1e-3))
    return all(fits(blocked, start + turn * i / n) for i in range(n + 1))


def test_rotation_takes_the_shorter_free_arc_exactly() -> None:
    rng = random.Random(7)
    tried = 0
    for _ in range(150):
        pts = _cloud(rng, rng.randint(1, 3), 0.6)
        blocked = blocked_headings(pts, BOX)
        a, b = rng.uniform(0, math.pi), rng.uniform(0, math.pi)
        if not (fits(blocked, a) and fits(blocked, b)):
            continue
        tried += 1
        up = mod_pi(b - a)
        down = math.pi - up
        free_up, free_down = _sampled_free(blocked, a, up), _sampled_free(blocked, a, -down)
        turn = rotation(blocked, a, b)
        expected = [t for t, free in ((up, free_up), (-down, free_down)) if free]
        if not expected:
            assert turn is None
        else:
            assert turn is not None
            assert abs(turn) == pytest.approx(min(abs(t) for t in expected), abs=1e-12)
            assert math.isclose(mod_pi(a + turn), mod_pi(b), abs_tol=1e-9) or math.isclose(
                abs(mod_pi(a + turn) - mod_pi(b)), math.pi, abs_tol=1e-9
            )
    assert tried > 25
    assert rotation((), 0.2, 0.2) == 0.0
    assert rotation((), 0.1, math.pi - 0.1) == pytest.approx(-0.2)  # the short way round, across 0


def test_sweep_test_matches_the_convex_hull_of_the_two_boxes() -> None:
    rng = random.Random(11)
    for _ in range(200):
        theta = rng.uniform(0, math.pi)
        dx, dy = rng.uniform(-1, 1), rng.uniform(-1, 1)
        hull = shapely.union(_shapely_box(BOX, theta), _shapely_box(BOX, theta, dx, dy)).convex_hull
        q = (rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5))
        d = hull.distance(Point(q)) if not hull.contains(Point(q)) else -hull.exterior.distance(Point(q))
        if abs(d) > 1e-9:
            assert sweep_clear([q], BOX, theta, dx, dy) is (d > 0), (theta, dx, dy, q)
    assert sweep_clear([], BOX, 0.0, 1.0, 0.0)


def test_scan_points_and_margin() -> None:
    assert scan_margin(4, 2.0, 0.01) == pytest.approx(2.0 * math.sin(math.pi / 4) + 0.03)
    assert scan_points((), 2.0) == BLIND and swept_class(place(BLIND, BOX)) is SafetyClass.U
    pts = scan_points((1.0, 2.0, 0.5, 2.0), 2.0)  # beams at 0 and pi hit; the others saw nothing
    assert [c for p in pts for c in p] == pytest.approx([1.0, 0.0, -0.5, 0.0])
    assert moved_points([(1.0, 0.0)], 1.0, 2.0, math.pi / 2)[0] == pytest.approx((1.0, 3.0))


def _corridor(half_width: float, length: float = 3.0, step: float = 0.05) -> tuple[tuple[float, float], ...]:
    """Two walls along x at +-half_width, as scan-like points."""
    xs = [-length + i * step for i in range(int(2 * length / step) + 1)]
    return tuple((x, sy * half_width) for x in xs for sy in (-1.0, 1.0))


def test_a_corridor_holds_only_the_headings_along_it() -> None:
    p = place(_corridor(0.3), BOX)
    assert swept_class(p) is SafetyClass.SM
    assert 0 in p.fitting and all(k in (0, 1, 11) for k in p.fitting)
    assert swept_theta_d(p, math.pi / 2) == 0.0  # the wall is at +-y: the paper's theta_d is 0
    assert swept_class(place((), BOX)) is SafetyClass.S and swept_theta_d(place((), BOX), 0.0) is None
    assert swept_class(place(_corridor(0.1), BOX)) is SafetyClass.U


def test_moves_in_a_corridor_keep_the_heading_and_pay_alpha() -> None:
    u = place(_corridor(0.3), BOX)
    params = CostParams(alpha=2.0, torque=1.0, model=Model.SWEPT)
    # v 0.5 m ahead along the corridor, turned by pi/2: its bin 6 is u's bin 0
    v_pts = moved_points(_corridor(0.3), 0.0, 0.0, -math.pi / 2)  # the same walls in v's frame
    v = place(v_pts, BOX)
    table = moves(u, v, moved_points(v_pts, 0.5, 0.0, math.pi / 2), 0.5, 0.0, math.pi / 2, BOX, params)
    straight = table[0][6]
    assert straight is not None and straight.turn == pytest.approx(0.0, abs=1e-12)
    assert straight.cost == pytest.approx(2.0 * 0.5)  # alpha: v cannot turn all round
    assert table[0][0] is None  # across the corridor at v: the box does not fit there
    hops = moves(u, v, moved_points(v_pts, 0.5, 0.0, math.pi / 2), 0.5, 0.0, math.pi / 2, BOX,
                 CostParams(alpha=2.0, metric=Metric.HOPS))  # fmt: skip
    assert hops[0][6] is not None and hops[0][6].cost == pytest.approx(2.0)


def test_moves_in_the_open_charge_the_actual_rotation() -> None:
    free = place((), BOX)
    params = CostParams(alpha=3.0, torque=2.0)
    table = moves(free, free, (), 1.0, 0.0, 0.0, BOX, params)
    for h in range(BINS):
        for h2 in range(BINS):
            m = table[h][h2]
            assert m is not None
            turn = min(abs(h - h2), BINS - abs(h - h2)) * math.pi / BINS
            assert m.cost == pytest.approx(1.0 + 2.0 * turn)  # no alpha, no worst-case pi/2
            assert m.option == "A" or abs(m.turn) < turn - 1e-12 or turn == 0  # A on a tie


def test_a_wall_across_the_way_blocks_every_move() -> None:
    wall = tuple((0.5, -2.0 + 0.05 * i) for i in range(81))  # a wall at x = 0.5 between u and v
    u = place(wall, BOX)
    v_pts = moved_points(wall, -1.0, 0.0, 0.0)
    v = place(v_pts, BOX)
    table = moves(u, v, wall, 1.0, 0.0, 0.0, BOX, CostParams())
    assert all(m is None for row in table for m in row)


def test_move_motion_steps_are_small_and_end_where_the_move_does() -> None:
    for option in ("A", "B"):
        mv = Move(1.0, option, -0.7, 0.0)
        poses = move_motion((0.0, 0.0), (1.0, 0.5), mv, 0.3)
        assert poses[0] == pytest.approx((0.0, 0.0, 0.3))
        assert poses[-1] == pytest.approx((1.0, 0.5, mod_pi(0.3 - 0.7)))
        for p, q in itertools.pairwise(poses):
            assert math.hypot(q[0] - p[0], q[1] - p[1]) <= 0.02 + 1e-12
            turn = abs(q[2] - p[2]) % math.pi
            assert min(turn, math.pi - turn) <= 0.035 + 1e-12
        moving = [p for p, q in itertools.pairwise(poses) if (p[0], p[1]) != (q[0], q[1])]
        assert all(p[2] == pytest.approx(mod_pi(0.3 - 0.7 if option == "A" else 0.3)) for p in moving[1:])


def test_the_cost_map_carries_the_model_only_when_it_is_not_paper() -> None:
    assert "model" not in cost_to_map(CostParams())
    swept = CostParams(alpha=2.0, model=Model.SWEPT)
    assert cost_to_map(swept)["model"] == "swept"
    assert cost_from_map(cost_to_map(swept)) == swept
    assert cost_from_map({"model": "paper"}) == CostParams()
    with pytest.raises(FieldError, match="model"):
        cost_from_map({"model": "round"})
    obj = ObjectSpec(0.8, 0.4)
    paper = Mission(obj, CostParams(), 3)
    assert decode_mission(encode_mission(paper)) == paper
    assert b"model" not in encode_mission(paper)
    assert decode_mission(encode_mission(Mission(obj, swept, 3))).cost.model is Model.SWEPT
