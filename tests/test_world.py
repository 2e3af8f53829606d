"""The world model: line of sight, own-frame sensing, caching and the mutations that invalidate it."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from worlds import random_scenario

from agent.core.types import NeighborObs, SensorReading
from sim_world.links import clear_segments
from sim_world.scenario import load_scenario, parse_scenario, shipped_scenarios
from sim_world.world import World, wrap_angle

PI = math.pi


def scenario(robots, *, obstacles=(), doors=(), comm_range=3.0, bounds=(-10, -10, 10, 10), **extra):
    data = {
        "name": "w",
        "bounds": list(bounds),
        "obstacles": [list(map(list, p)) for p in obstacles],
        "doors": list(doors),
        "object": {"length": 0.8, "width": 0.4},
        "comm_range": comm_range,
        "robots": [list(r) for r in robots],
        "goal": 0,
        "start": 0,
        **extra,
    }
    return parse_scenario(data)


def rect(x0, y0, x1, y1):
    return [[x0, y0], [x1, y0], [x1, y1], [x0, y1]]


def random_world(n=200, seed=1, comm_range=1.5, side=10.0, doors_closed=False) -> World:
    data = {
        "name": "rnd",
        "bounds": [0, 0, side, side],
        "obstacles": [rect(2, 2, 4, 6), [[6, 1], [9, 2], [7, 4]], rect(5, 6, 8, 6.5)],
        "doors": [{"name": "d", "polygon": rect(5, 6.5, 8, 7), "closed": doors_closed}],
        "object": {"length": 0.8, "width": 0.4},
        "comm_range": comm_range,
        "robots": {"count": n, "seed": seed, "min_separation": 0.05},
        "goal": 0,
        "start": 1,
    }
    return World(parse_scenario(data))


# --- own-frame sensing ----------------------------------------------------------------------------------


def test_three_robot_world_in_own_frames():
    # 0 at the origin facing +y, 1 one metre east facing +x, 2 two metres north facing -x
    w = World(scenario([(0, 0, PI / 2), (1, 0, 0), (0, 2, PI)], bounds=(-5, -4, 6, 7)))
    r0 = w.sense(0)
    assert [n.id for n in r0.neighbors] == [1, 2]
    n1, n2 = r0.neighbors
    assert n1.range == pytest.approx(1.0)
    assert n1.bearing == pytest.approx(-PI / 2)  # east is to the right of a robot facing north
    assert n1.rel_heading == pytest.approx(-PI / 2)
    assert n2.range == pytest.approx(2.0)
    assert n2.bearing == pytest.approx(0.0)  # straight ahead
    assert n2.rel_heading == pytest.approx(PI / 2)
    # nearest wall of 0: bottom wall (y=-4) at 4 m, i.e. straight behind it
    assert r0.obstacle_range == pytest.approx(4.0)
    assert r0.obstacle_bearing == pytest.approx(-PI)

    r2 = w.sense(2)  # facing -x, so robot 0 (due south) is to its left
    assert [n.id for n in r2.neighbors] == [0, 1]
    assert r2.neighbors[0].bearing == pytest.approx(PI / 2)
    assert r2.neighbors[0].rel_heading == pytest.approx(-PI / 2)
    assert r2.neighbors[1].range == pytest.approx(math.sqrt(5))
    assert r2.neighbors[1].bearing == pytest.approx(wrap_angle(math.atan2(-2, 1) - PI))
    assert r2.neighbors[1].rel_heading == pytest.approx(-PI)  # wrapped into [-pi, pi)
    assert r2.obstacle_range == pytest.approx(5.0)  # top wall y=7, left wall x=-5: both 5; left wins the tie
    assert r2.obstacle_bearing == pytest.approx(0.0)  # the left wall (-x) is straight ahead


def test_reading_types_and_angle_ranges():
    w = random_world()
    for reading in w.sense_all().values():
        assert isinstance(reading, SensorReading)
        assert -PI <= reading.obstacle_bearing < PI
        for n in reading.neighbors:
            assert isinstance(n, NeighborObs)
            assert -PI <= n.bearing < PI and -PI <= n.rel_heading < PI
            assert 0 <= n.range <= w.comm_range


def test_wrap_angle():
    a = np.array([0.0, PI, -PI, 3 * PI, -3 * PI, 2 * PI - 1e-12, -1e-17, 7.0])
    w = wrap_angle(a)
    assert np.all((w >= -PI) & (w < PI))
    assert w[1] == pytest.approx(-PI) and w[2] == pytest.approx(-PI)
    assert w[7] == pytest.approx(7.0 - 2 * PI)


def test_comm_range_is_inclusive():
    w = World(scenario([(0, 0, 0), (3, 0, 0), (0, 3.0000001, 0)], comm_range=3.0))
    assert w.neighbors() == {0: (1,), 1: (0,), 2: ()}


# --- nearest obstacle -----------------------------------------------------------------------------------


def test_nearest_obstacle_point_and_bearing():
    w = World(scenario([(0, 0, PI / 2), (7, 7, 0)], obstacles=[rect(2, -1, 3, 1)], bounds=(-10, -10, 10, 10)))
    d, p = w.nearest_obstacle(0)
    assert d == pytest.approx(2.0) and p == pytest.approx((2.0, 0.0))
    assert w.sense(0).obstacle_bearing == pytest.approx(-PI / 2)  # obstacle east, robot faces north
    d, p = w.nearest_obstacle(1)
    assert d == pytest.approx(3.0)  # right wall x=10 and top wall y=10 are both 3 away; right wins
    assert p == pytest.approx((10.0, 7.0))


def test_robot_inside_or_on_obstacle_has_zero_range_and_bearing():
    w = World(scenario([(2.5, 0, 1.0), (2, 0.5, 1.0), (0, 0, 0)], obstacles=[rect(2, -1, 3, 1)]))
    for rid in (0, 1):
        r = w.sense(rid)
        assert r.obstacle_range == 0.0 and r.obstacle_bearing == 0.0
        assert r.neighbors == ()  # every segment from inside O intersects O
    assert w.nearest_obstacle(0) == (0.0, pytest.approx((2.5, 0.0)))


def test_open_door_does_not_count_for_d_min_but_closed_does():
    doors = [{"name": "d", "polygon": rect(1, -1, 2, 1)}]
    w = World(scenario([(0, 0, 0)], doors=doors))
    assert w.sense(0).obstacle_range == pytest.approx(10.0)
    w.set_door("d", True)
    assert w.sense(0).obstacle_range == pytest.approx(1.0)
    assert w.nearest_obstacle(0)[1] == pytest.approx((1.0, 0.0))


# --- line of sight ----------------------------------------------------------------------------------------


def test_line_of_sight_blocked_by_obstacle():
    w = World(scenario([(0, 0, 0), (4, 0, 0), (0, 3, 0)], obstacles=[rect(1.5, -1, 2.5, 1)], comm_range=5.5))
    nb = w.neighbors()
    assert 1 not in nb[0] and 2 in nb[0]
    assert nb[1] == (2,)  # (4,0)-(0,3) passes above the block


def test_touching_an_obstacle_blocks():
    # the segment grazes the corner (2, 1) exactly
    w = World(scenario([(0, 1, 0), (4, 1, 0)], obstacles=[rect(1.5, -1, 2.5, 1)], comm_range=5))
    assert w.neighbors() == {0: (), 1: ()}


def test_closed_door_blocks_open_door_does_not():
    doors = [{"name": "gate", "polygon": rect(1.5, -1, 2.5, 1), "closed": True}]
    w = World(scenario([(0, 0, 0), (4, 0, 0)], doors=doors, comm_range=5))
    assert w.neighbors() == {0: (), 1: ()}
    assert w.door_closed("gate")
    w.set_door("gate", False)
    assert w.neighbors() == {0: (1,), 1: (0,)}
    assert [n.id for n in w.sense(0).neighbors] == [1]
    w.set_door("gate", True)
    assert w.sense(0).neighbors == ()


def test_walls_do_not_block_sight():
    # the outer walls are obstacles for d_min only
    w = World(scenario([(-9.9, 0, 0), (-9.9, 2, 0)], comm_range=3))
    assert w.neighbors() == {0: (1,), 1: (0,)}


def test_neighbors_symmetric_and_consistent_with_sense():
    w = random_world(n=300, comm_range=1.2)
    nb = w.neighbors()
    readings = w.sense_all()
    poses = w.poses()
    obstacles = w.obstacle_geometry()
    for i, js in nb.items():
        assert list(js) == sorted(js)
        assert tuple(n.id for n in readings[i].neighbors) == js
        for j in js:
            assert i in nb[j]
    # brute force on a sample: distance rule and line of sight with shapely directly
    ids = w.robot_ids()
    for i in ids[:40]:
        expect = []
        for j in ids:
            if j == i:
                continue
            (xi, yi, _), (xj, yj, _) = poses[i], poses[j]
            line = shapely.LineString([(xi, yi), (xj, yj)] if i < j else [(xj, yj), (xi, yi)])
            if math.hypot(xj - xi, yj - yi) <= w.comm_range and not line.intersects(obstacles):
                expect.append(j)
        assert nb[i] == tuple(expect)


def test_sense_single_matches_batched():
    w = random_world(n=150, doors_closed=True)
    singles = {rid: w.sense(rid) for rid in w.robot_ids()}  # no snapshot yet: the one-robot path
    assert w.sense_all() == singles


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_sense_single_matches_batched_with_the_carried_object(seed):
    """The one-robot path gives the object's notice and its returns as the snapshot does (a carrier
    asks a few robots a round: sim_world/transport/swept.py): scans with noise, a robot under the box."""
    from sim_world.carried_view import CarriedObject

    base = random_world(n=150, seed=seed, doors_closed=True)
    data = base.scenario.to_json() | {"sensing": {"scan": {"beams": 36, "max_range": 1.7, "noise": 0.01}}}
    rng = np.random.default_rng(seed)
    for k in range(3):
        w = World(parse_scenario(data))
        x, y, _h = w.pose(int(rng.integers(len(w.robot_ids()))))  # on a robot: it is under the box
        t = float(rng.uniform(-PI, PI))
        sweep = tuple(
            (x + 0.05 * j * math.cos(t), y + 0.05 * j * math.sin(t), t + 0.1 * j) for j in range(1, 6)
        )
        w.set_carried(CarriedObject(w.scenario.obj, (x, y, t), sweep, 8 + k))
        singles = {rid: w.sense(rid) for rid in w.robot_ids()}
        every = w.sense_all()
        assert sum(r.carried is not None for r in every.values()) > 0
        assert every == singles


def test_obstacle_geometry_includes_closed_doors_only():
    w = random_world(doors_closed=False)
    open_area = w.obstacle_geometry().area
    w.set_door("d", True)
    assert w.obstacle_geometry().area == pytest.approx(open_area + 1.5)


# --- invariance under a rigid motion of the whole world -------------------------------------------------


@pytest.mark.parametrize(("angle", "shift"), [(0.7, (3.0, -2.0)), (-2.3, (-40.0, 15.0)), (PI, (0.0, 0.0))])
def test_rigid_motion_gives_same_readings(angle, shift):
    rng = np.random.default_rng(4)
    robots = [(float(x), float(y), float(h)) for x, y, h in zip(
        rng.uniform(-5, 5, 60), rng.uniform(-5, 5, 60), rng.uniform(-PI, PI, 60)
    )]  # fmt: skip
    obstacles = [rect(-1, -1, 1, 0.5), [[2, 2], [4, 2.5], [3, 4]]]
    big = (-100, -100, 100, 100)  # walls far away, so the nearest point is always an obstacle
    c, s = math.cos(angle), math.sin(angle)

    def move(x, y):
        return (c * x - s * y + shift[0], s * x + c * y + shift[1])

    moved_robots = [(*move(x, y), h + angle) for x, y, h in robots]
    moved_obstacles = [[list(move(x, y)) for x, y in p] for p in obstacles]
    a = World(scenario(robots, obstacles=obstacles, comm_range=2.5, bounds=big)).sense_all()
    b = World(scenario(moved_robots, obstacles=moved_obstacles, comm_range=2.5, bounds=big)).sense_all()
    assert a.keys() == b.keys()

    def angle_close(u, v):
        return abs(wrap_angle(u - v)) < 1e-9

    for rid in a:
        ra, rb = a[rid], b[rid]
        assert [n.id for n in ra.neighbors] == [n.id for n in rb.neighbors]
        for na, nb in zip(ra.neighbors, rb.neighbors):
            assert na.range == pytest.approx(nb.range, abs=1e-9)
            assert angle_close(na.bearing, nb.bearing)
            assert angle_close(na.rel_heading, nb.rel_heading)
        assert ra.obstacle_range == pytest.approx(rb.obstacle_range, abs=1e-9)
        if ra.obstacle_range > 0:
            assert angle_close(ra.obstacle_bearing, rb.obstacle_bearing)


# --- mutations and the cache ------------------------------------------------------------------------------


def test_ids_continue_after_largest_ever_used():
    w = World(scenario([(0, 0, 0), (1, 0, 0), (2, 0, 0)]))
    assert w.robot_ids() == [0, 1, 2]
    w.remove_robot(2)
    assert w.add_robot(3, 0, 0.5) == 3  # 2 is never reused
    w.remove_robot(0)
    assert w.robot_ids() == [1, 3]
    assert w.pose(3) == (3.0, 0.0, 0.5)
    assert w.poses() == {1: (1.0, 0.0, 0.0), 3: (3.0, 0.0, 0.5)}


def test_add_remove_and_door_changes_invalidate_the_cache():
    doors = [{"name": "gate", "polygon": rect(1.5, 1.5, 2.5, 2.5)}]
    w = World(scenario([(0, 0, 0), (1, 0, 0)], doors=doors, comm_range=5))
    v0 = w.version
    first = w.sense_all()
    assert w.sense_all() == first  # cached
    assert [n.id for n in first[0].neighbors] == [1]

    new = w.add_robot(0, 1, 0)
    assert w.version == v0 + 1
    assert [n.id for n in w.sense_all()[0].neighbors] == [1, new]
    assert w.neighbors()[new] == (0, 1)

    w.remove_robot(1)
    assert w.version == v0 + 2
    assert [n.id for n in w.sense(0).neighbors] == [new]
    assert 1 not in w.sense_all()

    behind_gate = w.add_robot(4, 3, 0)
    assert behind_gate in w.neighbors()[new]
    w.set_door("gate", True)  # (0, 1)-(4, 3) crosses the gate
    assert w.version == v0 + 4
    assert behind_gate not in w.neighbors()[new]
    assert behind_gate not in [n.id for n in w.sense(new).neighbors]
    w.set_door("gate", True)  # already closed: not a change
    assert w.version == v0 + 4
    w.set_door("gate", False)
    assert w.version == v0 + 5
    assert behind_gate in w.neighbors()[new]


def test_returned_dicts_are_copies():
    w = World(scenario([(0, 0, 0), (1, 0, 0)]))
    w.sense_all().clear()
    w.neighbors().clear()
    assert len(w.sense_all()) == 2 and len(w.neighbors()) == 2


def test_unknown_ids_and_doors_raise_key_error_with_message():
    w = World(scenario([(0, 0, 0)], doors=[{"name": "gate", "polygon": rect(1, 1, 2, 2)}]))
    with pytest.raises(KeyError, match="no live robot with id 7"):
        w.pose(7)
    with pytest.raises(KeyError, match="no live robot with id 7"):
        w.sense(7)
    with pytest.raises(KeyError, match="no live robot with id 7"):
        w.remove_robot(7)
    with pytest.raises(KeyError, match="no live robot with id 7"):
        w.nearest_obstacle(7)
    with pytest.raises(KeyError, match=r"no door named 'back' \(doors: gate\)"):
        w.set_door("back", True)
    with pytest.raises(KeyError, match="no door named 'back'"):
        w.door_closed("back")


def test_add_robot_outside_bounds_or_not_finite_is_rejected():
    w = World(scenario([(0, 0, 0)]))
    with pytest.raises(ValueError, match="not strictly inside bounds"):
        w.add_robot(10, 0, 0)
    with pytest.raises(ValueError, match="finite"):
        w.add_robot(math.nan, 0, 0)
    assert w.robot_ids() == [0]


def test_world_does_not_change_the_scenario():
    s = scenario([(0, 0, 0), (1, 0, 0)], doors=[{"name": "gate", "polygon": rect(1, 1, 2, 2)}])
    w = World(s)
    w.set_door("gate", True)
    w.remove_robot(0)
    assert World(s).robot_ids() == [0, 1] and not World(s).door_closed("gate")


def test_single_robot_and_empty_world():
    w = World(scenario([(0, 0, 0)]))
    assert w.sense_all()[0].neighbors == ()
    w.remove_robot(0)
    assert w.sense_all() == {} and w.neighbors() == {}


# --- scale ------------------------------------------------------------------------------------------------


def test_thousand_robot_sense_all():
    w = random_world(n=1000, comm_range=0.6, side=18.0)
    readings = w.sense_all()
    assert len(readings) == 1000
    degree = np.mean([len(r.neighbors) for r in readings.values()])
    assert 3 < degree < 30


def _pairs_in_range(world: World) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    _, poses = world._arrays()
    xy = poses[:, :2]
    a, b = np.triu_indices(len(xy), k=1)
    length = np.hypot(xy[b, 0] - xy[a, 0], xy[b, 1] - xy[a, 1])
    near = length <= world.comm_range
    return xy, a[near], b[near], length[near]


@pytest.mark.parametrize("name", shipped_scenarios())
def test_line_of_sight_asks_shapely_only_where_it_could_be_blocked_and_agrees(name):
    world = World(load_scenario(name))
    for door in [None, *world.door_names()]:
        if door is not None:
            world.set_door(door, not world.door_closed(door))
        xy, a, b, length = _pairs_in_range(world)
        d_min, _ = world._nearest(xy)
        spec = ~world._obs().blocked(xy[a], xy[b])
        assert np.array_equal(clear_segments(world._obs().blocked, xy, a, b, d_min, length), spec)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(2, 90), door_closed=st.booleans())
def test_line_of_sight_with_the_discs_is_the_rule_on_random_worlds(seed, n, door_closed):
    world = World(parse_scenario(random_scenario(seed, n, 1.0, 0.0, "euclidean", door_closed)))
    xy, a, b, length = _pairs_in_range(world)
    d_min, _ = world._nearest(xy)
    spec = ~world._obs().blocked(xy[a], xy[b])
    assert np.array_equal(clear_segments(world._obs().blocked, xy, a, b, d_min, length), spec)


@pytest.mark.parametrize("limit", [None, 3])
def test_neighbors_from_the_links_are_the_readings_neighbours(limit):
    """World.neighbors() without a snapshot (from the links) is the readings' adjacency, door closed or
    open, robots removed, under max_neighbours too."""
    import dataclasses

    for closed in (False, True):
        base = random_world(n=300, seed=4, doors_closed=closed)
        world = World(dataclasses.replace(base.scenario, max_neighbours=limit))
        world.remove_robot(5)
        got = world.neighbors()  # no snapshot yet: the links' adjacency
        spec = {rid: tuple(n.id for n in r.neighbors) for rid, r in world.sense_all().items()}
        assert got == spec
        assert world.neighbors() == spec  # and the snapshot's, now there is one
