"""A swept move's turns in place miss what either robot's scan saw, as its translation does.

A move's turn at u used to be checked against u's scan only and its turn at v against v's only; on the
shipped fig9_arena three tree moves turned the box over a point that v's scan saw."""

from __future__ import annotations

import math
import random
from collections.abc import Sequence

from hypothesis import given, settings
from hypothesis import strategies as st

from agent.core.swept.moves import Move, moves
from agent.core.swept.place import Box, Point, moved_points, place, scan_margin
from agent.core.types import CostParams
from sim_world.reference.swept import SweptReference, plan
from sim_world.scenario import load_scenario, parse_scenario
from sim_world.world import World

BOX = Box(0.45, 0.25)


def _hit(points: Sequence[Point], box: Box, start: float, turn: float) -> Point | None:
    """A point inside the box centred on the origin while it turns from start by turn [rad], found at
    headings 1 mrad apart or closer (it can miss a graze, never report one that is not there)."""
    n = max(1, math.ceil(abs(turn) / 1e-3))
    a, b = box.a * (1 - 1e-9), box.b * (1 - 1e-9)  # clear of the closed arcs' float noise
    for k in range(n + 1):
        th = start + turn * k / n
        c, s = math.cos(th), math.sin(th)
        for x, y in points:
            if abs(c * x + s * y) <= a and abs(-s * x + c * y) <= b:
                return (x, y)
    return None


def _turn_hits(
    both: Sequence[Point], box: Box, m: Move, start: float, pose: tuple[float, float, float]
) -> Point | None:
    """What a move from heading start at u to v at pose (dx, dy, phi) passes over while it turns in
    place, of both robots' points (given in u's frame): at u for option A, at v for B; None for a
    screw (option C), whose samples are screw_clear's."""
    dx, dy, phi = pose
    if m.option == "A":
        return _hit(both, box, start, m.turn)
    if m.option == "B":
        c, s = math.cos(phi), math.sin(phi)
        at_v = [(c * (x - dx) + s * (y - dy), -s * (x - dx) + c * (y - dy)) for x, y in both]
        return _hit(at_v, box, start - phi, m.turn)
    return None


def _cloud(rng: random.Random, n: int, spread: float) -> list[Point]:
    return [(rng.uniform(-spread, spread), rng.uniform(-spread, spread)) for _ in range(n)]


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_no_admitted_turn_in_place_passes_over_a_point_of_either_robot(seed: int) -> None:
    rng = random.Random(seed)
    dx, dy, phi = rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-math.pi, math.pi)
    # points mostly beyond the box's half width, so that some headings fit and some turns pass
    u_pts = [p for p in _cloud(rng, rng.randint(0, 10), 1.3) if math.hypot(*p) > BOX.b]
    v_own = [p for p in _cloud(rng, rng.randint(0, 10), 1.3) if math.hypot(*p) > BOX.b]
    v_pts = moved_points(v_own, dx, dy, phi)
    u, v = place(tuple(u_pts), BOX), place(tuple(v_own), BOX)
    table = moves(u, v, v_pts, dx, dy, phi, BOX, CostParams(alpha=2.0, torque=1.0, model="swept"))
    for h, row in enumerate(table):
        for m in row:
            if m is not None:
                assert _turn_hits([*u_pts, *v_pts], BOX, m, u.headings[h], (dx, dy, phi)) is None, (h, m)


def _tree_turn_hits(
    world: World, ref: SweptReference, box: Box
) -> list[tuple[tuple[int, int], tuple[int, int]]]:
    """The reference tree's moves whose turn in place passes over a point of either robot's scan."""
    poses = world.poses()
    bad = []
    for a, b in ref.next.items():
        m = None if b is None else ref.move(a, b)
        if b is None or m is None:
            continue
        (xu, yu, tu), (xv, yv, tv) = poses[a[0]], poses[b[0]]
        c, s = math.cos(tu), math.sin(tu)
        dx, dy, phi = c * (xv - xu) + s * (yv - yu), -s * (xv - xu) + c * (yv - yu), tv - tu
        u_place, v_place = ref.robots[a[0]].place, ref.robots[b[0]].place
        both = [*u_place.points, *moved_points(v_place.points, dx, dy, phi)]
        if _turn_hits(both, box, m, u_place.headings[a[1]], (dx, dy, phi)) is not None:
            bad.append((a, b))
    return bad


def test_fig9_arenas_tree_turns_nowhere_over_a_point_the_other_robot_saw() -> None:
    data = load_scenario("fig9_arena").to_json()
    data["cost"] = data.get("cost", {}) | {"model": "swept"}
    world = World(parse_scenario(data))
    scn = world.scenario
    ref = plan(world, scn.obj, scn.cost, scn.goal)
    scan = world.scan
    assert scan is not None
    box = Box.inflated(scn.obj, scan_margin(scan.beams, scan.max_range, scan.noise, scn.obj))
    # The three tree moves that the rule of one scan per turn let through: each an option A whose
    # turn at u started with the box over a point of v's scan (inside the margin). Whatever moves
    # between those states now turns over no point of either scan.
    poses = world.poses()
    for a, b in [((25, 2), (37, 0)), ((137, 0), (138, 8)), ((142, 3), (143, 6))]:
        m = ref.move(a, b)
        if m is not None:
            (xu, yu, tu), (xv, yv, tv) = poses[a[0]], poses[b[0]]
            c, s = math.cos(tu), math.sin(tu)
            pose = (c * (xv - xu) + s * (yv - yu), -s * (xv - xu) + c * (yv - yu), tv - tu)
            u_place, v_place = ref.robots[a[0]].place, ref.robots[b[0]].place
            both = [*u_place.points, *moved_points(v_place.points, *pose)]
            assert _turn_hits(both, box, m, u_place.headings[a[1]], pose) is None, (a, b, m)
    assert sum(1 for b in ref.next.values() if b is not None) > 800  # a whole tree to look at
    assert _tree_turn_hits(world, ref, box) == []
