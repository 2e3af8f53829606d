"""Robots making way for the carried object (issue 28, docs/transport.md "Robots make way"): the object
in the world's readings, the pure choice of where a robot goes (agent/core/makeway.py), the world's
move op, and in memory a transport during which the robots move out of its way."""

from __future__ import annotations

import json
import math
from functools import cache

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from shapely.geometry import Point

from agent.core.makeway import MARGIN, in_sweep, must_move, plan_reading, where_to
from agent.core.types import NeighborObs, ObjectNotice, ObjectSpec, SensorReading
from deploy.launch.memory.carry import carry_memory
from sim_world.carried_view import CarriedObject
from sim_world.scenario import load_scenario, parse_scenario
from sim_world.transport.carried import Carrying
from sim_world.transport.spec import spec_of
from sim_world.world import World
from sim_world.world_ops import OpError, apply_op
from tests.test_transport import touches
from tests.test_transport_run import offline_world

BOX = ObjectSpec(length=0.4, width=0.2)
BEAMS = 36


def _notice(pose: tuple[float, float, float], sweep: tuple[tuple[float, float, float], ...]) -> ObjectNotice:
    return ObjectNotice(BOX.length, BOX.width, pose, sweep, 8, 1.0, 0.0)


poses = st.tuples(
    st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(-math.pi, math.pi)
)  # the object near the robot, own frame


@settings(max_examples=60, deadline=None)
@given(
    pose=poses,
    sweep=st.lists(poses, max_size=6),
    beams=st.lists(st.floats(0.05, 2.0), min_size=BEAMS, max_size=BEAMS),
    others=st.lists(st.tuples(st.floats(0.01, 1.5), st.floats(-math.pi, math.pi)), max_size=8),
)
# found once: a subnormal heading makes a slab's direction tiny, and its crossing at +-inf
@example(pose=(0.0, 0.5, 2.2250738585e-313), sweep=[(0.0, 0.0, 0.0)], beams=[1.0] * BEAMS, others=[])
def test_a_robot_goes_only_where_it_senses_room_away_from_the_sweep(pose, sweep, beams, others) -> None:
    notice = _notice(pose, tuple(sweep))
    reading = SensorReading(
        neighbors=tuple(NeighborObs(k + 1, r, b, 0.0) for k, (r, b) in enumerate(others)),
        obstacle_range=min(beams),
        obstacle_bearing=0.0,
        scan=tuple(beams),
        scan_range=2.0,
        carried=notice,
    )
    goal = where_to(reading)
    if not must_move(reading):
        assert goal is None  # a robot the sweep does not cover stays
        return
    if goal is None:
        return  # no room it can sense: it stays
    x, y = goal
    assert not in_sweep(notice, np.array([[x, y]]), MARGIN)[0]
    # within what the beams either side of its bearing saw
    step = 2 * math.pi / BEAMS
    k = math.floor((math.atan2(y, x) % (2 * math.pi)) / step) % BEAMS
    assert math.hypot(x, y) <= min(beams[k], beams[(k + 1) % BEAMS]) - MARGIN + 1e-9
    for r, b in others:
        assert math.hypot(x - r * math.cos(b), y - r * math.sin(b)) >= 2 * MARGIN - 1e-9


def test_without_a_scan_it_stays_within_the_disc_its_nearest_obstacle_leaves_free() -> None:
    reading = SensorReading(
        (), 0.6, 0.0, carried=_notice((0.1, 0.0, 0.0), ((0.3, 0.0, 0.0),))._replace(clear_range=0.6)
    )
    goal = where_to(reading)
    assert goal is not None and math.hypot(*goal) <= 0.6 - MARGIN
    assert not in_sweep(reading.carried, np.array([goal]), MARGIN)[0]  # type: ignore[arg-type]


def test_the_planner_takes_the_reading_without_the_objects_returns() -> None:
    plain = SensorReading((), 0.7, 0.3, scan=(0.5, 0.9, 2.0), scan_range=2.0)
    assert plan_reading(plain) is plain
    notice = _notice((0.3, 0.0, 0.0), ())._replace(clear_range=0.7, clear_bearing=0.3, hidden=((0, 1.5),))
    seen = SensorReading((), 0.2, 0.0, scan=(0.2, 0.9, 2.0), scan_range=2.0, carried=notice)
    planned = plan_reading(seen)
    assert planned == SensorReading((), 0.7, 0.3, scan=(1.5, 0.9, 2.0), scan_range=2.0)


def test_the_object_is_an_obstacle_in_the_readings_and_not_in_ground_truth() -> None:
    world = World(load_scenario("fig11a_rotation_penalty"))
    before = world.sense_all()
    area = world.obstacle_geometry().area
    x, y, _ = world.pose(0)
    obj = world.scenario.obj
    world.set_carried(CarriedObject(obj, (x + 0.6, y, 0.0), (), 8))
    after = world.sense_all()
    assert world.obstacle_geometry().area == pytest.approx(area)
    # robot 0 sees the object (d_min 0.2 m to its near side), and plans on what lies beyond it
    assert after[0].obstacle_range == pytest.approx(0.6 - obj.length / 2)
    assert after[0].carried is not None
    planned = plan_reading(after[0])
    assert (planned.obstacle_range, planned.obstacle_bearing) == pytest.approx(
        (before[0].obstacle_range, before[0].obstacle_bearing)
    )
    assert planned.scan == pytest.approx(before[0].scan)
    # links through the object are gone
    seg = {j for j in world.neighbors()[0]}
    assert seg <= {o.id for o in before[0].neighbors}
    world.set_carried(None)
    assert world.sense_all() == before


def test_the_world_moves_a_robot_to_a_goal_of_its_own_frame_and_refuses_a_bad_one() -> None:
    world = World(load_scenario("fig11a_rotation_penalty"))
    x, y, h = world.pose(3)
    apply_op(world, {"op": "move", "id": 3, "x": 0.1, "y": 0.0, "heading": 0.0})
    assert world.pose(3) == pytest.approx((x + 0.1 * math.cos(h), y + 0.1 * math.sin(h), h))
    with pytest.raises(OpError, match="not strictly inside the bounds"):
        apply_op(world, {"op": "move", "id": 3, "x": 1e6, "y": 0.0, "heading": 0.0})
    with pytest.raises(OpError, match="no live robot"):
        apply_op(world, {"op": "move", "id": 999, "x": 0.1, "y": 0.0, "heading": 0.0})


def test_the_world_service_journals_a_move_and_a_restarted_world_has_it(tmp_path) -> None:
    scn = load_scenario("fig11a_rotation_penalty")
    svc, journal = offline_world(scn, tmp_path / "world.journal")
    svc.admin("move", {"id": 3, "x": 0.1, "y": 0.05, "heading": 0.2})
    moved = svc.world.pose(3)
    journal.close()
    again, journal = offline_world(scn, tmp_path / "world.journal")
    journal.close()
    assert again.world.pose(3) == moved


@cache
def carried(name: str, model: str) -> tuple[World, Carrying]:
    doc = load_scenario(name).with_model(model).to_json()
    scn = parse_scenario(json.loads(json.dumps(doc)))
    world = World(scn)
    _, carrying = carry_memory(world, scn.mission, spec_of(scn), events=scn.events)
    return world, carrying


def test_the_robots_on_its_way_make_way_and_the_object_arrives_as_planned() -> None:
    world, carrying = carried("fig11a_rotation_penalty", "swept")
    block = carrying.block()
    assert block["status"] == "arrived", block["reason"]
    assert block["overlaps"] == 0
    assert block["robots_moved"] >= 5 and block["moved_distance"] > 0.0
    assert block["ratio"] == pytest.approx(1.0, abs=1e-6)
    poses = np.array([p[1:] for p in carrying.poses], dtype=float)
    assert not touches(poses, world.scenario.obj, world)
    # robots moved, and none stands in an obstacle
    obstacle = world.obstacle_geometry()
    assert not any(obstacle.contains(Point(x, y)) for x, y, _ in world.poses().values())


@pytest.mark.slow  # about 30 s: the swept swarm re-senses every round the object moves
def test_with_the_door_ahead_closing_while_robots_make_way_it_takes_the_other_door_and_arrives() -> None:
    doc = load_scenario("fig8_doors").with_model("swept").to_json()
    doc["events"] = [{"action": "close_door", "door": "upper", "round": 25}]
    doc["transport"] = {"speed": 0.02}
    scn = parse_scenario(doc)
    world = World(scn)
    _, carrying = carry_memory(world, scn.mission, spec_of(scn), events=scn.events)
    block = carrying.block()
    assert block["status"] == "arrived", block["reason"]
    assert block["start_round"] < 25 < block["arrival_round"]
    assert block["overlaps"] == 0 and block["robots_moved"] > 0
    poses = np.array([p[1:] for p in carrying.poses], dtype=float)
    at_wall = poses[np.abs(poses[:, 0] - 1.625) < 0.05]
    assert len(at_wall) and np.all(at_wall[:, 1] < 0.55)  # through the lower door
    assert not touches(poses, world.scenario.obj, world)


def test_a_robot_that_made_way_gives_the_answer_it_gave_from_its_old_place() -> None:
    from sim_world.transport.handed import HandedGuide
    from sim_world.transport.motion import Leg
    from sim_world.transport.stepper import Halt

    class Poses:
        def __init__(self) -> None:
            self.at = {1: (0.0, 0.0, 0.0), 2: (1.0, 0.0, 0.0)}

        def pose(self, rid: int) -> tuple[float, float, float]:
            return self.at[rid]

    world = Poses()
    asked: list[int] = []

    def guide(rid: int, pose: tuple[float, float, float]) -> Leg | Halt:
        asked.append(rid)
        if rid == 2:
            return Halt("at the goal, robot 2", arrived=True)
        x, y, _ = world.pose(2)
        return Leg(pose, 2, x, y, 0.0, "A")

    handed = HandedGuide(guide, world)  # type: ignore[arg-type]
    first = handed(1, (0.0, 0.0, 0.0))
    assert isinstance(first, Leg) and (first.x, first.y) == (1.0, 0.0)
    assert handed(2, (1.0, 0.0, 0.0)) == Halt("at the goal, robot 2", arrived=True)
    world.at[1] = (0.0, 0.3, 0.0)  # robot 1 made way
    world.at[2] = (1.0, 0.3, 0.0)  # and so did the goal, after answering
    assert handed(2, (1.0, 0.0, 0.0)) == Halt("at the goal, robot 2", arrived=True)
    assert asked.count(2) == 1
    again = handed(1, (0.0, 0.0, 0.5))
    assert isinstance(again, Leg) and (again.to, again.x, again.y) == (2, 1.0, 0.0)  # its old next place
    assert again.start == (0.0, 0.0, 0.5) and asked.count(1) == 1
    world.at[1] = (0.0, 0.0, 0.0)  # a robot at the place it answered from answers afresh
    handed(1, (0.0, 0.0, 0.0))
    assert asked.count(1) == 2
