"""The carried object in the result: poses along the path, checked against the true obstacles."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from agent.core.geometry import delta
from agent.core.swept.moves import Move
from agent.core.swept.place import HEADINGS
from deploy.launch.memory.lockstep import run_memory
from sim_world.carry import MAX_STEP, MAX_TURN, clearances, footprints, keyframes_to_poses
from sim_world.outputs import finish
from sim_world.reference.paper import paper_carry, paper_keyframes
from sim_world.reference.swept import swept_poses
from sim_world.result import ANIMATION_NAME, clear_outputs, failed_result
from sim_world.scenario import load_scenario, parse_scenario
from sim_world.world import World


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


def test_the_paper_headings_face_the_next_hop_then_align_at_sm_robots_and_keep_at_s_ones():
    world = World(load_scenario("fig11b_rotation_collision"))
    result = run_memory(world, world.scenario.mission).result(world)
    path, robots = result["path"], {r["id"]: r for r in result["robots"]}
    keys = paper_keyframes(world, path)
    a, b = robots[path[0]], robots[path[1]]
    assert delta(keys[0, 2], math.atan2(b["y"] - a["y"], b["x"] - a["x"])) < 1e-9
    for k, rid in enumerate(path[1:], start=1):
        r = robots[rid]
        if r["class"] == "SM":
            assert delta(keys[k, 2], r["theta_d"]) < 1e-9
            assert abs(keys[k, 2] - keys[k - 1, 2]) <= math.pi / 2 + 1e-12  # the nearer of the two
        else:
            assert keys[k, 2] == keys[k - 1, 2]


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
