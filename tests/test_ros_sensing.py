"""The ROS 2 sensors binding (agent/ros/, agent/zenoh/ros_sensors.py) against a driver written from the
specification (tests/ros_driver.py): its decoding and refusals without Zenoh, then swarms of agent
processes that sense only through ROS 2 topics, against the same swarms on the world service."""

from __future__ import annotations

import math

import numpy as np
import pytest
import ros_driver as drv

from agent.core.types import SensorReading
from agent.ros import cdr, readings
from agent.ros.readings import RobotTopics
from sim_world.scenario import load_scenario
from sim_world.world import World

ATT = b"\x01" + bytes(7) + bytes(8) + b"\x10" + bytes(16)  # seq 1, time 0, a 16-byte GID


def _sensed(world: World, rid: int) -> tuple[RobotTopics, SensorReading]:
    """A robot's book fed the driver's three messages, and what the world service would give it."""
    _d, a0, beams = drv.cast_scans(world)[rid]
    frame = f"robot_{rid}"
    want = world.sense(rid)
    book = RobotTopics(rid, frame)
    book.scan(drv.cdr(drv.scan(frame, a0, beams), drv.SCAN), ATT)
    book.neighbour_ids(drv.cdr(drv.ids([n.id for n in want.neighbors]), drv.IDS), ATT)
    assert book.neighbours(drv.cdr(drv.poses(frame, want.neighbors), drv.POSES), ATT)
    return book, want


def assert_same_reading(got: SensorReading, want: SensorReading) -> None:
    """Equal but for the LaserScan's float32 (range and angle) and the poses' trigonometry."""
    assert [n.id for n in got.neighbors] == [n.id for n in want.neighbors]
    for g, w in zip(got.neighbors, want.neighbors, strict=True):
        assert math.isclose(g.range, w.range, rel_tol=1e-12)
        assert abs(math.remainder(g.bearing - w.bearing, 2 * math.pi)) < 1e-12
        assert abs(math.remainder(g.rel_heading - w.rel_heading, 2 * math.pi)) < 1e-12
    assert got.obstacle_range == float(np.float32(want.obstacle_range))
    assert abs(math.remainder(got.obstacle_bearing - want.obstacle_bearing, 2 * math.pi)) < 1e-6
    assert got.scan == () and got.scan_range == 0.0


def test_type_hashes_are_rosbags_own():
    for msgtype, h in cdr.TYPE_HASH.items():
        assert drv.TS.hash_rihs01(msgtype) == h


@pytest.mark.parametrize("little", [True, False])
def test_the_decoder_reads_what_rosbags_encodes(little):
    ser = drv.TS.serialize_cdr
    s = cdr.laser_scan(
        bytes(
            ser(
                drv.scan("robot_3", 0.25, [1.0, 2.5, 0.5], stamp=7 * 10**9 + 5),
                drv.SCAN,
                little_endian=little,
            )
        )
    )
    assert (s.stamp_ns, s.frame_id, s.ranges) == (7 * 10**9 + 5, "robot_3", (1.0, 2.5, 0.5))
    assert (
        s.angle_min == 0.25 and s.angle_increment == float(np.float32(2 * math.pi / 3)) and s.range_max == 2.5
    )
    world = World(load_scenario("fig11a_rotation_penalty"))
    nbs = world.sense(3).neighbors
    p = cdr.pose_array(bytes(ser(drv.poses("robot_3", nbs), drv.POSES, little_endian=little)))
    assert p.frame_id == "robot_3" and len(p.poses) == len(nbs) > 0
    assert p.poses[0][0] == nbs[0].range * math.cos(nbs[0].bearing)
    assert cdr.uint32_array(bytes(ser(drv.ids([4, 0, 2**32 - 1]), drv.IDS, little_endian=little))) == (
        4,
        0,
        2**32 - 1,
    )
    dims = drv.TS.types["std_msgs/msg/MultiArrayDimension"]
    labelled = drv.ids([9])
    labelled.layout.dim = [dims(label="robots", size=1, stride=1)]
    assert cdr.uint32_array(bytes(ser(labelled, drv.IDS, little_endian=little))) == (9,)  # fmt: skip


def test_every_robot_of_a_shipped_world_reads_what_the_world_service_gives():
    world = World(load_scenario("fig8_doors"))
    for rid in world.robot_ids():
        book, want = _sensed(world, rid)
        assert book.reading is not None and not book.refused
        assert_same_reading(book.reading, want)


def test_a_full_circle_from_angle_zero_is_the_range_scan():
    beams = [2.0, 0.75, 3.0, 3.0]
    book = RobotTopics(1, "robot_1", scan_noise=0.01)
    book.scan(drv.cdr(drv.scan("robot_1", 0.0, beams), drv.SCAN), ATT)
    book.neighbour_ids(drv.cdr(drv.ids([]), drv.IDS), ATT)
    assert book.neighbours(drv.cdr(drv.poses("robot_1", []), drv.POSES), ATT)
    r = book.reading
    assert r is not None and r.scan == tuple(beams) and r.scan_range == 3.0 and r.scan_noise == 0.01
    assert (r.obstacle_range, r.obstacle_bearing) == (0.75, float(np.float32(math.pi / 2)))
    # a scan over part of the circle gives its nearest beam only
    book.scan(drv.cdr(drv.scan("robot_1", 0.0, beams, increment=0.1), drv.SCAN), ATT)
    assert (
        book.reading is not None
        and book.reading.scan == ()
        and book.reading.obstacle_bearing == float(np.float32(0.1))
    )
    # the reading's version is the older stamp of its scan and its poses, in seconds
    assert book.version == 0
    assert book.scan(drv.cdr(drv.scan("robot_1", 0.0, beams, stamp=7 * 10**9), drv.SCAN), ATT)
    assert book.version == 0 and book.reading.scan == tuple(beams)
    assert book.neighbours(drv.cdr(drv.poses("robot_1", [], stamp=7 * 10**9 + 3), drv.POSES), ATT)
    assert book.version == 7
    # a driver republishing the same sensing is no news
    v = book.version
    again = drv.cdr(drv.poses("robot_1", [], stamp=7 * 10**9), drv.POSES)
    assert not book.neighbours(again, ATT) and book.version == v  # fmt: skip


def test_bad_input_is_refused_and_counted_and_the_last_good_reading_stays():
    world = World(load_scenario("fig8_doors"))
    book, _want = _sensed(world, 5)
    before = book.reading
    samples = drv.bad_samples(ATT)
    for reason, kind, payload, att in samples:
        n = book.refused[reason]
        assert getattr(book, kind)(payload, att) is False
        assert book.refused[reason] == n + 1, (reason, payload)
    assert sum(book.refused.values()) == len(samples)
    # poses that are not one per id, or not finite, or at the robot itself
    nbs = world.sense(5).neighbors
    t = drv.TS.types
    for bad in (nbs[:-1], ()):
        assert not book.neighbours(drv.cdr(drv.poses("robot_5", bad), drv.POSES), ATT)
    msg = drv.poses("robot_5", nbs)
    msg.poses[0].position = t["geometry_msgs/msg/Point"](x=math.nan, y=0.0, z=0.0)
    assert not book.neighbours(drv.cdr(msg, drv.POSES), ATT)
    assert book.refused[readings.NEIGHBOUR_IDS] == 4 and book.refused[readings.NEIGHBOURS] == 1
    assert book.reading is before


def test_the_encoder_writes_what_rosbags_writes():
    """The world service's ROS 2 topics (sim_world/ros_topics.py) are encoded by agent/ros/cdr.py: byte
    for byte rosbags' CDR."""
    ranges = [1.0, 2.5, 0.5]
    got = cdr.encode_laser_scan(7 * 10**9 + 5, "robot_3", 0.25, 0.125, 2.5, ranges)
    msg = drv.scan("robot_3", 0.25, ranges, increment=0.125, stamp=7 * 10**9 + 5)
    assert got == drv.cdr(msg, drv.SCAN)
    nbs = World(load_scenario("fig11a_rotation_penalty")).sense(3).neighbors
    want = drv.cdr(drv.poses("robot_3", nbs, stamp=12), drv.POSES)
    rows = [(n.range * math.cos(n.bearing), n.range * math.sin(n.bearing), 0.0, 0.0, 0.0,
             math.sin(n.rel_heading / 2), math.cos(n.rel_heading / 2)) for n in nbs]  # fmt: skip
    assert cdr.encode_pose_array(12, "robot_3", rows) == want
    assert cdr.encode_uint32_array([4, 0, 7]) == drv.cdr(drv.ids([4, 0, 7]), drv.IDS)
    assert cdr.encode_uint32_array([]) == drv.cdr(drv.ids([]), drv.IDS)


def test_topic_names_are_checked_before_anything_starts():
    from agent.zenoh.ros_sensors import RosTopics

    RosTopics().check([1, 2, 3])
    RosTopics(scan="/scan").check([7])  # a robot alone may have the driver's plain names
    for bad, why in ((RosTopics(scan="/scan"), "same for several"), (RosTopics(scan="scan{id}"), "absolute"),
                     (RosTopics(neighbours="/r{rid}/n"), "only {id}")):  # fmt: skip
        with pytest.raises(ValueError, match=why):
            bad.check([1, 2])


def test_poses_that_come_before_their_ids_wait_for_them_and_only_newer_poses_refuse_them():
    """Nothing orders two topics on the way: a subscription that starts between a driver's ids and its
    poses hears the poses first, and a door that changes the neighbours can be heard in either order."""
    world = World(load_scenario("fig8_doors"))
    frame, nbs = "robot_5", world.sense(5).neighbors
    _d, a0, beams = drv.cast_scans(world)[5]
    ids_now = drv.cdr(drv.ids([n.id for n in nbs]), drv.IDS)
    book = RobotTopics(5, frame)
    book.scan(drv.cdr(drv.scan(frame, a0, beams), drv.SCAN), ATT)
    # no ids yet: the poses wait, and their ids make the reading
    assert not book.neighbours(drv.cdr(drv.poses(frame, nbs), drv.POSES), ATT)
    assert book.reading is None and not book.refused
    assert book.neighbour_ids(ids_now, ATT)
    assert_same_reading(book.reading, world.sense(5))
    # the neighbours change: poses of one fewer come before the ids that name them
    assert not book.neighbours(drv.cdr(drv.poses(frame, nbs[:-1]), drv.POSES), ATT)
    assert [n.id for n in book.reading.neighbors] == [n.id for n in nbs] and not book.refused
    assert not book.neighbour_ids(drv.cdr(drv.ids([2, 2]), drv.IDS), ATT)  # bad ids leave them waiting
    assert book.neighbour_ids(drv.cdr(drv.ids([n.id for n in nbs[:-1]]), drv.IDS), ATT)
    assert [n.id for n in book.reading.neighbors] == [n.id for n in nbs[:-1]]
    assert book.refused == {readings.NEIGHBOUR_IDS: 1}  # the repeated ids, not the poses
    # poses no ids matched are refused when newer poses come first, once
    assert not book.neighbours(drv.cdr(drv.poses(frame, nbs), drv.POSES), ATT)
    assert not book.neighbours(drv.cdr(drv.poses(frame, ()), drv.POSES), ATT)
    assert book.refused[readings.NEIGHBOUR_IDS] == 2
    assert [n.id for n in book.reading.neighbors] == [n.id for n in nbs[:-1]]
