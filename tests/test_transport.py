"""The transport stepper (sim_world/transport/): legs, guides and rounds on ground truth, sans-IO."""

from __future__ import annotations

import math
from functools import cache
from typing import Any

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.core.types import ObjectSpec
from deploy.launch.memory.lockstep import run_memory
from sim_world.carry import CUT_STEP, CUT_TURN, footprints
from sim_world.scenario import load_scenario, parse_scenario
from sim_world.transport.guidance import guide_of
from sim_world.transport.motion import Leg, corner
from sim_world.transport.stepper import Carried, Halt, Status, ground_of, path_length, run_legs, step
from sim_world.world import World
from tests.worlds import random_scenario

BOX = ObjectSpec(0.5, 0.2)


def inside_points(pose: np.ndarray, obj: ObjectSpec, n: int = 7) -> np.ndarray:
    """Points of the rectangle at `pose`, its edges and inside on an n x n grid [m]: an independent
    sampling of the footprint (the stepper checks with shapely distances of polygons)."""
    u = np.linspace(-0.5, 0.5, n)
    a, b = np.meshgrid(u * obj.length, u * obj.width)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.stack(
        [pose[0] + c * a.ravel() - s * b.ravel(), pose[1] + s * a.ravel() + c * b.ravel()], axis=1
    )


def touches(poses: np.ndarray, obj: ObjectSpec, world: World) -> bool:
    """Does any sampled point of any pose's rectangle lie in an obstacle or outside the arena?"""
    obstacle = world.obstacle_geometry()
    xmin, ymin, xmax, ymax = world.bounds
    for pose in poses:
        pts = inside_points(pose, obj)
        if np.any((pts[:, 0] <= xmin) | (pts[:, 0] >= xmax) | (pts[:, 1] <= ymin) | (pts[:, 1] >= ymax)):
            return True
        if not obstacle.is_empty and np.any(shapely.intersects_xy(obstacle, pts[:, 0], pts[:, 1])):
            return True
    return False


@given(
    st.tuples(*[st.floats(-3, 3)] * 3),
    st.tuples(st.floats(-3, 3), st.floats(-3, 3)),
    st.floats(-4, 4),
    st.sampled_from("ABC"),
    st.floats(0, 1),
)
@settings(max_examples=200, deadline=None)
def test_a_leg_goes_from_its_start_to_its_end_in_small_steps(start, end, turned, option, frac) -> None:
    leg = Leg(start, 1, end[0], end[1], turned, option)
    total = leg.effort(BOX)
    assert leg.pose_at(0.0, BOX) == pytest.approx(start, abs=1e-12)
    assert leg.pose_at(total, BOX) == leg.end()
    poses = leg.poses(frac * total, total, BOX)
    assert np.all(np.hypot(*np.diff(poses[:, :2], axis=0).T) <= CUT_STEP + 1e-12)
    assert np.all(np.abs(np.diff(poses[:, 2])) <= CUT_TURN + 1e-12)
    # the corner never moves faster than progress: speed [m per round] bounds every point of the box
    mid = leg.pose_at(frac * total, BOX)
    assert math.hypot(mid[0] - start[0], mid[1] - start[1]) <= frac * total + 1e-9
    assert abs(mid[2] - start[2]) * corner(BOX) <= frac * total + 1e-9


def test_a_leg_back_retraces_the_poses_it_came_by() -> None:
    from sim_world.transport.stepper import reverse

    for option in "ABC":
        leg = Leg((0.0, 0.0, 0.2), 2, 1.0, 0.5, 0.9, option)
        total = leg.effort(BOX)
        for f in (0.1, 0.4, 0.8):
            here = leg.pose_at(f * total, BOX)
            back = reverse(leg, here, 1)
            there = back.poses(0.0, back.effort(BOX), BOX)
            came = leg.poses(0.0, f * total, BOX)
            # every pose of the way back lies on the way it came (to the sampling's resolution)
            for p in there:
                d = np.hypot(came[:, 0] - p[0], came[:, 1] - p[1]) + np.abs(came[:, 2] - p[2])
                assert d.min() < 2 * CUT_STEP
            assert back.end() == pytest.approx(leg.start)


class Scripted:
    """A guide that sends the object from robot to robot toward robot `goal` in id order, each leg
    with the turn and option it is given."""

    def __init__(self, world: World, legs: list[tuple[float, str]], goal: int) -> None:
        self.world, self.legs, self.goal = world, legs, goal

    def __call__(self, rid: int, pose: tuple[float, float, float]) -> Leg | Halt:
        if rid == self.goal:
            return Halt("goal", arrived=True)
        nxt = rid + 1
        x, y, _ = self.world.pose(nxt)
        turned, option = self.legs[rid % len(self.legs)]
        return Leg(pose, nxt, x, y, turned, option)


@given(
    st.integers(0, 10_000),
    st.lists(st.tuples(st.floats(-3, 3), st.sampled_from("ABC")), min_size=1, max_size=6),
    st.floats(0.01, 0.5),
)
@settings(max_examples=25, deadline=None)
def test_the_object_never_touches_an_obstacle_whatever_it_is_told(seed, legs, speed) -> None:
    """A guide that ignores the obstacles entirely (robots in id order, random turns): every pose the
    object takes is clear by an independent sampling of its rectangle, and where the next part would
    touch, the object stops with a reason instead."""
    world = World(parse_scenario(random_scenario(seed, 12, 1.0, 0.0, "euclidean", bool(seed % 2))))
    ground = ground_of(BOX, world.obstacle_geometry(), world.bounds, world.poses())
    x, y, _ = world.pose(0)
    start = (x, y, 0.0)
    if touches(np.array([start]), BOX, world):
        return
    end, per_round, sampled = run_legs(start, Scripted(world, legs, 11), ground, speed, max_rounds=2000)
    taken = np.concatenate(sampled)
    assert not touches(taken, BOX, world)
    assert np.all(np.hypot(*np.diff(taken[:, :2], axis=0).T) <= CUT_STEP + 1e-9)
    assert end.status in (Status.ARRIVED, Status.STOPPED)
    if end.status is Status.STOPPED:
        assert "would touch an obstacle" in end.reason
    assert end.min_clearance > 0.0
    moved = np.hypot(*np.diff(np.array(per_round)[:, :2], axis=0).T)
    assert np.all(moved <= speed + 1e-9)


def test_silence_waits_while_the_tree_moves_and_stops_once_it_settled() -> None:
    world = World(parse_scenario(random_scenario(3, 5, 1.0, 0.0, "euclidean", False)))
    ground = ground_of(BOX, world.obstacle_geometry(), world.bounds, world.poses())

    def silent(rid: int, pose: tuple[float, float, float]) -> Leg | Halt:
        return Halt(f"robot {rid} has no route to the goal")

    x, y, _ = world.pose(4)
    s, _ = step(Carried((x, y, 0.0)), silent, ground, 0.1, settled=False)
    assert (s.status, s.pose) == (Status.WAITING, (x, y, 0.0))
    s, _ = step(s, silent, ground, 0.1, settled=True)
    assert s.status is Status.STOPPED and s.reason == "robot 4 has no route to the goal"


def test_a_changed_mind_sends_the_object_back_to_take_the_new_way() -> None:
    """Mid-leg, the robot the leg began at chooses another next hop: the object goes back to it along
    the poses it came by and then takes the new leg."""
    open_arena = parse_scenario(
        {
            "name": "open",
            "bounds": [0, 0, 6, 4],
            "obstacles": [],
            "object": {"length": 0.5, "width": 0.2},
            "comm_range": 2.5,
            "robots": [[1, 2, 0], [3, 2, 0], [1, 3.5, 0], [3, 3.5, 0]],
            "goal": 3,
            "start": 0,
        }
    )
    world = World(open_arena)
    ground = ground_of(BOX, world.obstacle_geometry(), world.bounds, world.poses())
    tree = {0: 1, 1: 3, 2: 3}

    def guide(rid: int, pose: tuple[float, float, float]) -> Leg | Halt:
        if rid == 3:
            return Halt("goal", arrived=True)
        x, y, _ = world.pose(tree[rid])
        return Leg(pose, tree[rid], x, y, 0.0, "A")

    s = Carried((1.0, 2.0, 0.0))
    for _ in range(5):
        s, _ = step(s, guide, ground, 0.2, settled=False)
    assert s.pose == pytest.approx((2.0, 2.0, 0.0))
    tree[0] = 2  # the tree re-formed: robot 0 now goes up
    poses = [s.pose]
    while s.status is not Status.ARRIVED:
        s, _ = step(s, guide, ground, 0.2, settled=True)
        poses.append(s.pose)
    xs = np.array(poses)
    assert np.min(xs[:, 0]) == pytest.approx(1.0)  # back at robot 0 before going up
    assert s.pose[:2] == pytest.approx((3.0, 3.5))
    assert s.travelled == pytest.approx(1.0 + 1.0 + 1.5 + 2.0)


@cache
def settled(name: str, model: str) -> tuple[World, dict[int, Any], dict[str, Any]]:
    """A shipped world with its swarm settled in memory: the world, the robots' reports, result.json."""
    world = World(load_scenario(name).with_model(model))
    done = run_memory(world, world.scenario.mission)
    assert done.converged
    return world, done.reports, done.result(world)


def carry_along_the_tree(world: World, reports: dict[int, Any], speed: float) -> Carried:
    scn = world.scenario
    guide = guide_of(world, reports)
    heading = guide.start_heading(scn.start)
    assert heading is not None
    x, y, _ = world.pose(scn.start)
    ground = ground_of(scn.obj, world.obstacle_geometry(), world.bounds, world.poses())
    end, _, sampled = run_legs((x, y, heading), guide, ground, speed, max_rounds=100_000)
    assert not touches(np.concatenate(sampled)[::5], scn.obj, world)
    return end


@pytest.mark.parametrize(
    ("name", "model"),
    [
        ("fig5_simple", "paper"),
        ("fig8_doors", "paper"),
        ("fig8_doors", "swept"),
        ("fig11a_rotation_penalty", "swept"),
        ("fig9b_wall_openings", "swept"),
    ],
)
def test_the_object_arrives_along_the_settled_tree(name: str, model: str) -> None:
    world, reports, result = settled(name, model)
    end = carry_along_the_tree(world, reports, 0.05)
    assert end.status is Status.ARRIVED, end.reason
    planned = path_length(result["carry"]["poses"])
    assert end.travelled <= 1.15 * planned
    assert end.travelled == pytest.approx(planned, rel=1e-3)
    assert end.min_clearance == pytest.approx(result["carry"]["min_clearance"], abs=2e-3)


def test_where_the_paper_models_box_would_hit_a_corner_it_stops_and_says_where() -> None:
    world, reports, result = settled("fig11a_rotation_penalty", "paper")
    assert not result["carry"]["collision_free"]
    end = carry_along_the_tree(world, reports, 0.05)
    assert end.status is Status.STOPPED
    assert end.reason.startswith("the move from robot 0 to robot 6 would touch an obstacle at")
    assert end.min_clearance > 0.0


def test_footprints_of_the_independent_check_agree_with_the_carry_module() -> None:
    pose = np.array([1.0, 2.0, 0.7])
    pts = inside_points(pose, BOX, n=2)
    corners = footprints(pose, BOX)[0]
    assert sorted(map(tuple, np.round(pts, 9))) == sorted(map(tuple, np.round(corners, 9)))


def test_a_door_closing_onto_the_object_stops_it_where_it_stands() -> None:
    """fig8's upper door closes while the box stands in the doorway: no motion is clear, and the reason
    says the object itself touches."""
    world, reports, _ = settled("fig8_doors", "paper")
    scn = world.scenario
    guide = guide_of(world, reports)
    x, y, _ = world.pose(scn.start)
    s = Carried((x, y, guide.start_heading(scn.start) or 0.0))
    while s.pose[0] < 1.6 and s.status is Status.MOVING:  # into the upper doorway
        ground = ground_of(scn.obj, world.obstacle_geometry(), world.bounds, world.poses())
        s, _ = step(s, guide, ground, 0.02, settled=False)
    assert s.status is Status.MOVING
    world.set_door("upper", True)
    ground = ground_of(scn.obj, world.obstacle_geometry(), world.bounds, world.poses())
    s, taken = step(s, guide, ground, 0.02, settled=True)
    assert s.status is Status.STOPPED and len(taken) == 1
    assert s.reason.startswith("the object touches an obstacle where it stands, at (1.6")
    world.set_door("upper", False)  # the cached world is shared with the other tests
