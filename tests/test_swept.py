"""The swept model's geometry (agent/core/swept/moves.py) against brute force, and its place in the cost map."""

from __future__ import annotations

import itertools
import math
import random

import numpy as np
import pytest
import shapely
from shapely import affinity
from shapely.geometry import MultiPoint, Point, box

from agent.core.fields import FieldError
from agent.core.geometry import mod_pi
from agent.core.swept.moves import Move, Moves, move_costs, move_motion, moves
from agent.core.swept.place import (
    BINS,
    BLIND,
    HEADINGS,
    SCREW_STEP,
    Box,
    Place,
    blocked_headings,
    fits,
    free_gaps,
    heading_bins,
    locate,
    moved_points,
    place,
    point_blocks,
    rotation,
    scan_margin,
    scan_points,
    screw_clear,
    sweep_clear,
    swept_class,
    swept_theta_d,
    turn_between,
    wire_scan,
)
from agent.core.types import CostParams, Metric, Mission, ObjectSpec, SafetyClass
from agent.protocol.messages import cost_from_map, cost_to_map, decode_mission, encode_mission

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
            footprint = _shapely_box(BOX, p.headings[k])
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
    obj = ObjectSpec(0.6, 0.8)  # MaxDim 1.0
    # the resolution, 3 sigma, and the half millimetre of the wire's rounding
    assert scan_margin(4, 2.0, 0.01, obj) == pytest.approx(2.5 * math.sin(math.pi / 4) + 0.03 + 0.0005)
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
    params = CostParams(alpha=2.0, torque=1.0, model="swept")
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
    swept = CostParams(alpha=2.0, model="swept")
    assert cost_to_map(swept)["model"] == "swept"
    assert cost_from_map(cost_to_map(swept)) == swept
    assert cost_from_map({"model": "paper"}) == CostParams()
    with pytest.raises(FieldError, match="model"):
        cost_from_map({"model": "round"})
    obj = ObjectSpec(0.8, 0.4)
    paper = Mission(obj, CostParams(), 3)
    assert decode_mission(encode_mission(paper)) == paper
    assert b"model" not in encode_mission(paper)
    assert decode_mission(encode_mission(Mission(obj, swept, 3))).cost.model == "swept"


def test_the_wire_scan_is_whole_millimetres_as_float32_and_a_rounded_max_range_beam_saw_nothing() -> None:
    scan = (0.1, 1.9004, 0.7, 1.9, 0.00049, 0.0, -1.0, math.nan, 70.0, math.inf)
    wired = wire_scan(scan)
    mm = (100, 1900, 700, 1900, 0, 0, 0, 0, 65535, 65535)  # NaN: nothing known, so the robot itself
    assert wired == tuple(float(np.float32(k / 1000)) for k in mm)
    assert wire_scan(wired) == wired and wire_scan(()) == ()
    pts = scan_points(wired[:4], 1.9004)  # 1.9004 rounds down to 1.9, yet it is the range: no hit
    assert (
        len(pts) == 2
        and pts[0] == pytest.approx((0.1, 0.0))
        and pts[1] == pytest.approx((-0.7, 0.0), abs=1e-7)
    )
    assert len(scan_points(wire_scan((1.899, 1.8996)), 1.9004)) == 1  # a millimetre short is a hit
    far = scan_points(wire_scan((70.0, 30.0)), 100.0)  # a beam past 65.535 m is one that saw nothing
    assert len(far) == 1 and far[0] == pytest.approx((-30.0, 0.0), abs=1e-5)


def test_a_gap_narrower_than_the_bins_gets_a_heading_at_its_middle() -> None:
    # two walls 0.22 m either side along x leave the box (half extents 0.45 x 0.2) a few degrees of
    # play round 0.4 rad, between the uniform bins 1 (0.26) and 2 (0.52)
    walls = moved_points(_corridor(0.22), 0.0, 0.0, 0.4)
    p = place(walls, BOX)
    assert p.gaps is not None and len(p.gaps) == 1
    lo, hi = p.gaps[0]
    assert hi - lo < math.pi / BINS and not any(lo < h < hi for h in HEADINGS)
    assert p.fitting == (2,) and p.headings[2] == pytest.approx((lo + hi) / 2)
    assert [h for k, h in enumerate(p.headings) if k != 2] == [h for k, h in enumerate(HEADINGS) if k != 2]
    assert place(walls, BOX) == p  # a function of the points: a neighbour gets the same
    assert heading_bins(None) == HEADINGS and place((), BOX).headings == HEADINGS
    assert place(_corridor(0.3), BOX).headings == HEADINGS  # bin 0 lies in that gap already


def _screw_gap(pts: list[tuple[float, float]], theta: float, turn: float, dx: float, dy: float) -> float:
    """The least distance [m] from the points to the box at 4,001 poses along the screw, 0 if touching."""
    s = np.linspace(0.0, 1.0, 4001)[:, None]
    th = theta + turn * s
    q = np.asarray(pts)
    px, py = q[:, 0] - s * dx, q[:, 1] - s * dy
    along = np.abs(np.cos(th) * px + np.sin(th) * py) - BOX.a
    across = np.abs(-np.sin(th) * px + np.cos(th) * py) - BOX.b
    return float(np.min(np.hypot(along.clip(min=0.0), across.clip(min=0.0))))


def test_the_screw_test_is_safe_and_nearly_exact_against_dense_sampling() -> None:
    rng = random.Random(13)
    clear = blocked = 0
    for _ in range(120):
        theta, turn = rng.uniform(0, math.pi), rng.uniform(-math.pi, math.pi)
        dx, dy = rng.uniform(-1, 1), rng.uniform(-1, 1)
        pts = _cloud(rng, rng.randint(1, 3), 1.5)
        gap = _screw_gap(pts, theta, turn, dx, dy)
        ok = screw_clear(pts, BOX, theta, turn, dx, dy)
        if gap == 0.0:
            assert not ok, (pts, theta, turn, dx, dy)  # never admits a touch
            blocked += 1
        elif gap > 2 * SCREW_STEP:
            assert ok, (pts, theta, turn, dx, dy)  # errs by no more than its step
            clear += 1
    assert clear > 20 and blocked > 20
    assert screw_clear([], BOX, 0.0, 1.0, 1.0, 0.0)


def test_a_move_turns_while_translating_only_where_neither_end_lets_it_turn_in_place() -> None:
    # v sits in a 0.6 m gap of a wall across the way (a door): the box fits there upright only, and
    # only a screw gets it from u (out in the open, at 45 degrees) through the door's posts
    door = tuple((x, 0.8) for x in (-1.5 + 0.05 * i for i in range(61)) if abs(x) > 0.3)
    u = place(door, BOX)
    v_pts = moved_points(door, 0.0, -0.8, 0.0)  # the same wall seen from v at (0, 0.8)
    v = place(v_pts, BOX)
    assert u.turns_freely and v.fitting and not v.turns_freely
    table = moves(u, v, door, 0.0, 0.8, 0.0, BOX, CostParams(torque=1.0))
    options = {m.option for row in table for m in row if m is not None}
    assert options == {"A", "B", "C"}
    for h, row in enumerate(table):
        for h2, m in enumerate(row):
            if m is not None and m.option == "C":
                assert screw_clear(door, BOX, u.headings[h], m.turn, 0.0, 0.8)
                assert not sweep_clear(door, BOX, u.headings[h], 0.0, 0.8)  # B's translation hits
                assert m.cost == pytest.approx(0.8 + abs(m.turn))


def test_a_screw_moves_poses_turn_with_the_distance() -> None:
    poses = move_motion((0.0, 0.0), (1.0, 0.0), Move(1.0, "C", 0.7, 0.2), 0.2)
    assert poses[0] == pytest.approx((0.0, 0.0, 0.2)) and poses[-1] == pytest.approx((1.0, 0.0, 0.9))
    assert all(p[2] == pytest.approx(0.2 + 0.7 * p[0]) for p in poses)
    assert len(poses) == 51  # 0.02 m steps bind here, not 0.035 rad ones


def _moves_cell_by_cell(
    u: Place,
    v: Place,
    v_points: tuple[tuple[float, float], ...],
    dx: float,
    dy: float,
    phi: float,
    box: Box,
    params: CostParams,
) -> Moves:
    """moves() as its docstring reads, one (h, h') at a time: the translations against every point,
    the turns in place at u and at v against both robots' points, the screws against the points
    within the box's reach of the segment, as moves() gives them."""
    d = 1.0 if params.metric is Metric.HOPS else math.hypot(dx, dy)
    translation = (1.0 if v.turns_freely else params.alpha) * params.force * d
    pts = [*u.points, *v_points]
    c, s = math.cos(phi), math.sin(phi)
    at_v = [*v.points, *((c * (x - dx) + s * (y - dy), -s * (x - dx) + c * (y - dy)) for x, y in u.points)]
    u_gaps, v_gaps = free_gaps(blocked_headings(pts, box)), free_gaps(blocked_headings(at_v, box))
    reach = math.hypot(box.a, box.b)
    near = [q for q in pts if _segment_gap(q, dx, dy) <= reach]  # what screw_clear's sampling sees
    table = []
    for h in range(BINS):
        row: list[Move | None] = []
        for h2 in range(BINS):
            best: Move | None = None
            if h in u.fitting and h2 in v.fitting:
                end = mod_pi(v.headings[h2] + phi)
                if sweep_clear(pts, box, end, dx, dy):
                    turn = turn_between(u_gaps, locate(u_gaps, u.headings[h]), locate(u_gaps, end))
                    if turn is not None:
                        best = Move(translation + params.torque * abs(turn), "A", turn, end)
                if sweep_clear(pts, box, u.headings[h], dx, dy):
                    start = locate(v_gaps, u.headings[h] - phi)
                    turn = turn_between(v_gaps, start, locate(v_gaps, v.headings[h2]))
                    if turn is not None and (best is None or abs(turn) < abs(best.turn)):
                        best = Move(translation + params.torque * abs(turn), "B", turn, u.headings[h])
                if best is None:
                    short = (end - u.headings[h] + math.pi / 2) % math.pi - math.pi / 2
                    for turn in (short, short - math.copysign(math.pi, short)):
                        if turn != 0.0 and screw_clear(near, box, u.headings[h], turn, dx, dy):
                            best = Move(translation + params.torque * abs(turn), "C", turn, u.headings[h])
                            break
            row.append(best)
        table.append(tuple(row))
    return tuple(table)


def _segment_gap(q: tuple[float, float], dx: float, dy: float) -> float:
    ll = dx * dx + dy * dy
    t = 0.0 if ll == 0.0 else min(1.0, max(0.0, (q[0] * dx + q[1] * dy) / ll))
    return math.hypot(q[0] - t * dx, q[1] - t * dy)


def test_moves_equal_the_cell_by_cell_reading_of_their_rules() -> None:
    rng = random.Random(17)
    params = CostParams(alpha=2.0, torque=1.0, model="swept")
    seen = set()
    for _ in range(24):
        u_pts = tuple(_cloud(rng, rng.randint(0, 8), 1.2))
        dx, dy, phi = rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-math.pi, math.pi)
        v_own = tuple(_cloud(rng, rng.randint(0, 8), 1.2))
        v_pts = moved_points(v_own, dx, dy, phi)
        u, v = place(u_pts, BOX), place(v_own, BOX)
        table = moves(u, v, v_pts, dx, dy, phi, BOX, params)
        assert table == _moves_cell_by_cell(u, v, v_pts, dx, dy, phi, BOX, params)
        seen |= {m.option for row in table for m in row if m is not None}
        # the batch core's costs alone are the very floats of the records, NaN where there is none
        costs = move_costs(u, v, v_pts, dx, dy, phi, BOX, params)
        assert costs.shape == (BINS, BINS)
        assert [[None if math.isnan(c) else c for c in row] for row in costs.tolist()] == [
            [None if m is None else m.cost for m in row] for row in table
        ]
    assert seen == {"A", "B", "C"}
