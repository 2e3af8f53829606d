"""From a robot's ROS 2 topics to its SensorReading, pure (docs/ros2.md, "A robot's sensors from ROS 2").

    /robot_<id>/scan            sensor_msgs/msg/LaserScan, frame robot_<id>: the obstacle distance
                                and bearing (its nearest beam) and, a full circle from angle 0, the
                                range scan
    /robot_<id>/neighbour_ids   std_msgs/msg/UInt32MultiArray: the neighbours' ids, in the order of
                                the poses of the next PoseArray
    /robot_<id>/neighbours      geometry_msgs/msg/PoseArray, frame robot_<id>: one pose a neighbour,
                                in the robot's own frame (range, bearing; the yaw its relative heading)

A driver publishes the ids before the poses they name; the poses make the reading, with the latest
ids and scan. Nothing orders two topics on the way (a subscription that starts between a driver's ids
and its poses, or a route that changes, delivers the poses first), so poses that do not match the
latest ids wait for the next ids; they are refused only when newer poses come first. Every sample must carry rmw_zenoh's attachment. Whatever is refused is counted by
reason, never raised: a robot keeps its last good reading. The reading's version is the older of its
scan's and its poses' header stamps, in whole seconds: the driver's clock, which the world service's
ROS 2 side (sim_world/ros_topics.py) runs on the world's versions so that an observer can tell a
robot that has taken a change from one that has not yet.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from typing import TypeVar

from agent.core.types import NeighborObs, SensorReading
from agent.ros import cdr, keys

T = TypeVar("T")

FULL_CIRCLE_TOLERANCE = 1e-5  # [rad] B * angle_increment against 2 pi: the beams are float32

# the reasons a sample is refused, as they show in a report's bad_reasons and result.json
ATTACHMENT = "ros_attachment"  # none, or not rmw_zenoh's 33 bytes
CDR = "ros_cdr"  # truncated, or not a CDR message of the topic's type
FRAME = "ros_frame"  # a header frame that is not the robot's
SCAN_RANGES = "ros_scan_ranges"  # no beams, or a beam NaN, infinite or negative; range_max not > 0
SCAN_ANGLES = "ros_scan_angles"  # angle_increment 0 or not finite; angle_min not finite
NEIGHBOURS = "ros_neighbours"  # a pose not finite, at the robot itself, or a zero quaternion
NEIGHBOUR_IDS = "ros_neighbour_ids"  # an id repeated or our own; poses unmatched when newer came


def _angle(a: float) -> float:
    """In (-pi, pi], as the world service's bearings are."""
    return math.atan2(math.sin(a), math.cos(a))


class RobotTopics:
    """One robot's readings as its topics make them, and what it refused, by reason."""

    def __init__(self, rid: int, frame: str, *, scan_noise: float = 0.0) -> None:
        self.rid = rid
        self.frame = frame
        self.scan_noise = scan_noise  # [m] sigma: a LaserScan does not say it; the robot's driver does
        self.refused: Counter[str] = Counter()
        self.reading: SensorReading | None = None
        self.version = 0  # [s] the reading's stamp: the older of its scan's and its poses'
        self._obstacle: tuple[float, float, tuple[float, ...], float] | None = None
        self._ids: tuple[int, ...] | None = None
        self._neighbours: tuple[NeighborObs, ...] | None = None
        self._waiting: cdr.PoseArray | None = None  # poses not one per the latest ids: theirs may come next
        self._stamps = [0, 0]  # [ns] the scan's and the poses' header stamps

    def scan(self, payload: bytes, attachment: bytes | None) -> bool:
        """A LaserScan sample; True if the reading changed."""
        msg = self._decoded(cdr.laser_scan, payload, attachment)
        if msg is None or not self._in_frame(msg.frame_id):
            return False
        inc, a0, beams = msg.angle_increment, msg.angle_min, msg.ranges
        if inc == 0.0 or not math.isfinite(inc) or not math.isfinite(a0):
            self.refused[SCAN_ANGLES] += 1
            return False
        if not beams or not all(math.isfinite(b) and b >= 0.0 for b in beams):
            self.refused[SCAN_RANGES] += 1
            return False
        if not (math.isfinite(msg.range_max) and msg.range_max > 0.0):
            self.refused[SCAN_RANGES] += 1
            return False
        self._stamps[0] = msg.stamp_ns
        d_min = min(beams)
        k = beams.index(d_min)  # the first nearest beam: a tie goes to the lower index
        full = a0 == 0.0 and abs(len(beams) * inc - 2.0 * math.pi) <= FULL_CIRCLE_TOLERANCE
        self._obstacle = (d_min, _angle(a0 + k * inc), beams if full else (), msg.range_max if full else 0.0)
        return self._make()

    def neighbour_ids(self, payload: bytes, attachment: bytes | None) -> bool:
        """The ids of the next PoseArray; they change no reading by themselves."""
        ids = self._decoded(cdr.uint32_array, payload, attachment)
        if ids is None:
            return False
        if len(set(ids)) != len(ids) or self.rid in ids:
            self.refused[NEIGHBOUR_IDS] += 1
            return False
        self._ids = ids
        waiting, self._waiting = self._waiting, None
        if waiting is not None and len(waiting.poses) == len(ids):
            return self._posed(waiting)
        self._waiting = waiting
        return False

    def neighbours(self, payload: bytes, attachment: bytes | None) -> bool:
        """A PoseArray sample; True if the reading changed."""
        msg = self._decoded(cdr.pose_array, payload, attachment)
        if msg is None or not self._in_frame(msg.frame_id):
            return False
        if self._waiting is not None:
            self.refused[NEIGHBOUR_IDS] += 1  # newer poses came before any ids matched these
            self._waiting = None
        if self._ids is None or len(self._ids) != len(msg.poses):
            self._waiting = msg
            return False
        return self._posed(msg)

    def _posed(self, msg: cdr.PoseArray) -> bool:
        """Poses one per the latest ids; True if the reading changed."""
        assert self._ids is not None
        seen = []
        for nid, (x, y, _z, qx, qy, qz, qw) in zip(self._ids, msg.poses, strict=True):
            rng = math.hypot(x, y)
            norm = qx * qx + qy * qy + qz * qz + qw * qw
            if not (math.isfinite(rng) and rng > 0.0 and math.isfinite(norm) and norm > 0.0):
                self.refused[NEIGHBOURS] += 1
                return False
            # the yaw of a quaternion of any norm (a driver need not normalise it)
            yaw = math.atan2(2.0 * (qw * qz + qx * qy), qw * qw + qx * qx - qy * qy - qz * qz)
            seen.append(NeighborObs(nid, rng, math.atan2(y, x), yaw))
        self._neighbours = tuple(seen)
        self._stamps[1] = msg.stamp_ns
        return self._make()

    def _decoded(self, decode: Callable[[bytes], T], payload: bytes, attachment: bytes | None) -> T | None:
        """The sample's message; None if its attachment or its CDR is refused (and counted)."""
        if not self._attached(attachment):
            return None
        try:
            return decode(payload)
        except cdr.CdrError:
            self.refused[CDR] += 1
            return None

    def _in_frame(self, frame_id: str) -> bool:
        """Is the message in this robot's own frame? (Counted if not.)"""
        if frame_id != self.frame:
            self.refused[FRAME] += 1
            return False
        return True

    def _attached(self, attachment: bytes | None) -> bool:
        try:
            keys.parse_attachment(attachment if attachment is not None else b"")
        except ValueError:
            self.refused[ATTACHMENT] += 1
            return False
        return True

    def _make(self) -> bool:
        """True if the reading or its version changed."""
        if self._obstacle is None or self._neighbours is None:
            return False
        version = min(self._stamps) // 1_000_000_000
        d_min, bearing, beams, reach = self._obstacle
        reading = SensorReading(
            self._neighbours, d_min, bearing, beams, reach, self.scan_noise if beams else 0.0
        )
        if reading == self.reading and version == self.version:
            return False  # a driver republishes at its rate: only a change is news
        if reading != self.reading:
            self.reading = reading
        self.version = version
        return True
