"""The carried object in the result: poses along the path, checked against the true obstacles."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.core.geometry import delta
from agent.core.swept.moves import Move
from agent.core.swept.place import HEADINGS
from deploy.launch.memory.lockstep import run_memory
from sim_world.carry import MAX_STEP, MAX_TURN, clearances, footprints, keyframes_to_poses
from sim_world.outputs import finish
from sim_world.reference.paper import _aligned, paper_carry, paper_keyframes, plan
from sim_world.reference.swept import swept_poses
from sim_world.result import ANIMATION_NAME, clear_outputs, failed_result, follow_path
from sim_world.scenario import SCENARIO_DIR, load_scenario, parse_scenario, shipped_scenarios
from sim_world.world import World

FIG6 = World(load_scenario("fig6_complex"))


def open_world(**cost: object) -> World:
    """Five robots in a row across an empty 6 x 3 m arena: nothing for the object to hit."""
    return World(
        parse_scenario(
            {
                "name": "open",
                "bounds": [0, 0, 6, 3],
                "obstacles": [],
                "object": {"length": 0.8, "width": 0.4},
                "comm_range": 1.5,
                "robots": [[1 + i, 1.5 + 0.2 * (i % 2), 0.3 * i] for i in range(5)],
                "goal": 4,
                "start": 0,
                "cost": {"alpha": 1.0, "torque": 1.0, **cost},
            }
        )
    )


def assert_spaced(poses: np.ndarray) -> None:
    steps = np.hypot(*np.diff(poses[:, :2], axis=0).T)
    turns = [delta(a, b) for a, b in zip(poses[:-1, 2], poses[1:, 2])]
    assert steps.max() <= MAX_STEP and max(turns) <= MAX_TURN
    assert np.all((poses[:, 2] >= 0) & (poses[:, 2] < math.pi))


@pytest.mark.parametrize("name", ["fig11b_rotation_collision", "fig5_simple"])
def test_the_poses_run_from_the_start_robot_to_the_goal_in_small_steps(name):
    world = World(load_scenario(name))
    result = run_memory(world, world.scenario.mission).result(world)
    poses = np.array(result["carry"]["poses"])
    robots = {r["id"]: r for r in result["robots"]}
    start, goal = robots[result["start"]], robots[result["goal"]]
    assert poses[0, :2] == pytest.approx([start["x"], start["y"]], abs=1e-6)
    assert poses[-1, :2] == pytest.approx([goal["x"], goal["y"]], abs=1e-6)
    assert_spaced(poses)
    # every robot of the path is one of the poses (the object is centred on it on its way)
    for rid in result["path"]:
        assert np.min(np.hypot(poses[:, 0] - robots[rid]["x"], poses[:, 1] - robots[rid]["y"])) < 1e-6


def _reference_path(world: World) -> list[int]:
    scn = world.scenario
    ref = plan(world, scn.obj, scn.cost, scn.goal)
    return follow_path({i: r.next_hop for i, r in ref.robots.items()}, scn.start, scn.goal)


def _at_alpha(name: str, alpha: float) -> World:
    data = json.loads((SCENARIO_DIR / f"{name}.json").read_text())
    return World(parse_scenario({**data, "cost": {**data["cost"], "alpha": alpha}}))


def _assert_paper_headings(world: World, path: list[int]) -> None:
    """Section 3.3 as this project reads it: the start faces its next hop, every SM robot holds its
    theta_d (mod pi), every S robot turns in place onto its next link's heading, and only an SM -> SM
    link turns while it translates."""
    obj, keys = world.scenario.obj, paper_keyframes(world, path)
    xy = np.array([world.pose(i)[:2] for i in path])
    at = [np.flatnonzero(np.hypot(*(keys[:, :2] - p).T) < 1e-12) for p in xy]
    assert sum(len(a) for a in at) == len(keys)  # every keyframe sits on a robot of the path
    sm = [world.nearest_obstacle(i)[0] < obj.max_dim / 2 for i in path]
    (x0, y0), (x1, y1) = xy[0], xy[1]
    first = math.atan2(y1 - y0, x1 - x0)
    assert delta(keys[0, 2], _aligned(world, path[0], obj) if sm[0] else first) < 1e-9
    if sm[0]:  # of theta_d and theta_d + pi, the one nearer the bearing to the next hop
        assert abs(keys[0, 2] - first) <= math.pi / 2 + 1e-12
    for k, rid in enumerate(path):
        if sm[k]:
            assert len(at[k]) == 1 and delta(keys[at[k][0], 2], _aligned(world, rid, obj)) < 1e-9
        elif k + 1 < len(path):
            (xa, ya), (xb, yb) = xy[k], xy[k + 1]
            want = _aligned(world, path[k + 1], obj) if sm[k + 1] else math.atan2(yb - ya, xb - xa)
            assert delta(keys[at[k][-1], 2], want) < 1e-9  # the heading it leaves with
        if k + 1 < len(path):
            leave, arrive = keys[at[k][-1], 2], keys[at[k + 1][0], 2]
            assert abs(arrive - leave) <= (math.pi / 2 + 1e-12 if sm[k] and sm[k + 1] else 0.0)


def test_the_paper_headings_face_the_next_hop_hold_theta_d_at_sm_robots_and_turn_at_s_ones():
    for world in (World(load_scenario("fig11b_rotation_collision")), _at_alpha("fig6_complex", 0.0)):
        path = _reference_path(world)
        assert len(path) > 10
        _assert_paper_headings(world, path)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(2, 25))
def test_any_walk_turns_only_at_s_robots_or_along_sm_links_and_never_hits_while_turning_in_place(seed, n):
    world = FIG6
    obj, geometry = world.scenario.obj, world.obstacle_geometry()
    adjacency = world.neighbors()
    ok = [i for i in world.robot_ids() if world.nearest_obstacle(i)[0] >= obj.min_dim / 2]
    rng = np.random.default_rng(seed)
    path = [int(rng.choice(ok))]
    while len(path) < n:
        nxt = [v for v in adjacency[path[-1]] if v in set(ok) and v not in path]
        if not nxt:
            break
        path.append(int(rng.choice(nxt)))
    if len(path) < 2:
        return
    _assert_paper_headings(world, path)
    # a turn in place happens at an S robot only, and clears everything by d_min - MaxDim/2
    keys = paper_keyframes(world, path)
    for a, b in itertools.pairwise(keys):
        if a[0] == b[0] and a[1] == b[1] and a[2] != b[2]:
            poses = keyframes_to_poses([a, b])
            rid = next(i for i in path if world.pose(i)[:2] == (a[0], a[1]))
            d_min = world.nearest_obstacle(rid)[0]
            assert d_min >= obj.max_dim / 2
            assert clearances(poses, obj, geometry, world.bounds).min() >= d_min - obj.max_dim / 2 - 1e-9


def test_fig6s_all_s_detour_is_carried_clear_where_the_heading_kept_at_s_robots_hit():
    world = _at_alpha("fig6_complex", 3.0)
    path = _reference_path(world)
    assert all(world.nearest_obstacle(i)[0] >= world.scenario.obj.max_dim / 2 for i in path)
    assert paper_carry(world, path)["min_clearance"] > 0.15
    # main's rule (heading kept at S robots, turned linearly along links) dragged it into a wall
    obj, xy = world.scenario.obj, np.array([world.pose(i)[:2] for i in path])
    kept = np.full(len(path), math.atan2(*(xy[1] - xy[0])[::-1]))
    old = keyframes_to_poses(np.column_stack([xy, kept]))
    assert clearances(old, obj, world.obstacle_geometry(), world.bounds).min() == 0.0


def test_keyframes_turn_in_place_the_way_they_say_even_the_long_way():
    # a quarter turn the long way round (3 pi / 2 counter-clockwise), in place, then a translation
    poses = keyframes_to_poses([[0, 0, 0.0], [0, 0, 1.5 * math.pi], [1, 0, 1.5 * math.pi]])
    fewest = math.ceil(1.5 * math.pi / MAX_TURN) + math.ceil(1 / MAX_STEP) + 1
    assert fewest <= len(poses) <= fewest + 2  # cut a hair finer than the bounds, no finer
    turning = poses[poses[:, 0] == 0]
    assert np.all(np.diff(turning[:, 2]) > 0)  # counter-clockwise all the way, never back
    assert turning[-1, 2] == pytest.approx(1.5 * math.pi)
    assert (
        np.diff(poses[:, 2]).max() <= MAX_TURN
        and np.hypot(*np.diff(poses[:, :2], axis=0).T).max() <= MAX_STEP
    )
    assert keyframes_to_poses([]).shape == (0, 3)
    assert keyframes_to_poses([[1, 2, 3]]).tolist() == [[1, 2, 3]]
    assert len(keyframes_to_poses([[1, 2, 3], [1, 2, 3]])) == 1  # a repeated keyframe adds nothing


def test_a_swept_path_follows_each_moves_option_and_turn():
    world = open_world()
    (x0, y0, h0), (x1, _, h1), (x2, y2, h2) = (world.pose(i) for i in range(3))
    # 0 -> 1: turn at robot 0 from its bin 0 onto robot 1's bin 1, then translate (A);
    # 1 -> 2: translate at that heading, then turn at robot 2 onto its bin 11 (B)
    turn_a = HEADINGS[1] + h1 - (HEADINGS[0] + h0)
    turn_b = (HEADINGS[11] + h2 - (HEADINGS[1] + h1) + math.pi / 2) % math.pi - math.pi / 2
    moves = {((0, 0), (1, 1)): Move(1.0, "A", turn_a, 0.0), ((1, 1), (2, 11)): Move(1.0, "B", turn_b, 0.0)}

    def heading(s: tuple[int, int]) -> float:  # an open world's places keep the uniform bins
        return HEADINGS[s[1]] + world.pose(s[0])[2]

    poses = swept_poses(world, [(0, 0), (1, 1), (2, 11)], lambda a, b: moves.get((a, b)), heading)
    at0 = poses[np.hypot(poses[:, 0] - x0, poses[:, 1] - y0) < 1e-9]
    assert delta(at0[0, 2], h0) < 1e-9 and delta(at0[-1, 2], h1 + HEADINGS[1]) < 1e-9 and len(at0) > 1
    between = (poses[:, 0] > x0 + 1e-9) & (poses[:, 0] < x1 - 1e-9)
    assert np.all([delta(t, h1 + HEADINGS[1]) < 1e-9 for t in poses[between, 2]])  # A travels turned
    at2 = poses[np.hypot(poses[:, 0] - x2, poses[:, 1] - y2) < 1e-9]
    assert delta(at2[0, 2], h1 + HEADINGS[1]) < 1e-9  # B arrives unturned ...
    assert delta(at2[-1, 2], h2 + HEADINGS[11]) < 1e-9 and len(at2) > 1  # ... and turns there
    assert_spaced(np.column_stack([poses[:, :2], poses[:, 2] % math.pi]))
    with pytest.raises(ValueError, match="no admissible move"):
        swept_poses(world, [(0, 0), (2, 0)], lambda a, b: None, heading)


def test_an_open_world_is_collision_free_with_the_clearance_of_the_tightest_pose():
    world = open_world()
    result = run_memory(world, world.scenario.mission).result(world)
    carry = result["carry"]
    assert result["path"] == [0, 1, 2, 3, 4]
    assert carry["collision_free"] is True
    poses = np.array(carry["poses"])
    # the only obstacle is the arena's edge: the clearance is the lowest corner's distance to it
    corners = footprints(poses, world.scenario.obj)
    lowest = min(
        corners[..., 0].min(), corners[..., 1].min(), 6 - corners[..., 0].max(), 3 - corners[..., 1].max()
    )
    assert carry["min_clearance"] == pytest.approx(lowest, abs=1e-5)


def test_the_paper_path_of_the_narrow_l_is_reported_colliding():
    world = World(load_scenario("fig11b_rotation_collision"))
    result = run_memory(world, world.scenario.mission).result(world)
    carry = result["carry"]
    assert result["path"] and carry["collision_free"] is False and carry["min_clearance"] == 0.0
    clear = clearances(carry["poses"], world.scenario.obj, world.obstacle_geometry(), world.bounds)
    assert np.any(clear == 0.0) and np.all(clear >= 0.0)


def test_no_path_carries_nothing():
    world = World(load_scenario("fig11b_rotation_collision"))
    assert paper_carry(world, []) == {"poses": [], "collision_free": True, "min_clearance": None}
    assert failed_result(world, "x", transport="zenoh")["carry"]["poses"] == []


def test_clearances_see_obstacles_and_the_arena_edge():
    world = World(load_scenario("fig11b_rotation_collision"))
    obj, geometry, bounds = world.scenario.obj, world.obstacle_geometry(), world.bounds
    # in the 0.4 m corridor (y 0.8 .. 1.2) lying along it: 0.05 m each side; across it: overlapping
    along, across = clearances([[2.9, 1.0, 0.0], [2.9, 1.0, math.pi / 2]], obj, geometry, bounds)
    assert along == pytest.approx(0.05) and across == 0.0
    # out over the arena's edge
    assert clearances([[0.1, 3.0, 0.0]], obj, geometry, bounds)[0] == 0.0


@pytest.mark.slow
def test_a_run_folder_gets_the_animation_and_a_new_run_clears_it(tmp_path):
    world = open_world()
    result = run_memory(world, world.scenario.mission).result(world)
    finish(result, world, tmp_path)
    gif = tmp_path / ANIMATION_NAME
    assert gif.read_bytes()[:6] == b"GIF89a"
    assert json.loads((tmp_path / "result.json").read_text())["carry"] == result["carry"]
    clear_outputs(tmp_path)
    assert not gif.exists()
    # without a path there is nothing to animate
    finish(failed_result(world, "x", transport="memory"), world, tmp_path)
    assert not gif.exists() and (tmp_path / "network.png").exists()


@pytest.mark.parametrize("name", shipped_scenarios())
def test_collides_is_clearances_at_most_zero(name):
    """The pictures' collision marks without the distances (carry.collides) are clearances() <= 0 on
    random poses over every shipped world, doors both ways, some on the arena's edge."""
    from sim_world.carry import clearances, collides, obstacles

    scn = load_scenario(name)
    xmin, ymin, xmax, ymax = scn.bounds
    rng = np.random.default_rng(7)
    poses = np.column_stack(
        [rng.uniform(xmin, xmax, 400), rng.uniform(ymin, ymax, 400), rng.uniform(-math.pi, math.pi, 400)]
    )
    poses[:20, 0] = xmin + scn.obj.length / 2  # a corner on the left edge when straight
    poses[:20, 2] = 0.0
    for doors in ({}, {d.name: not d.closed for d in scn.doors}):
        geometry = obstacles(scn, doors)
        want = clearances(poses, scn.obj, geometry, scn.bounds) <= 0.0
        assert np.array_equal(collides(poses, scn.obj, geometry, scn.bounds), want)
