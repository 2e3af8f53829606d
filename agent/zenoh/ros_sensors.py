"""Sensing from ROS 2 topics over rmw_zenoh (docs/ros2.md, "A robot's sensors from ROS 2").

RosSensors (agent.interfaces.Sensors) serves one robot, BulkRosSensors (BulkSensors) every robot of a
packed process; both subscribe on their own Zenoh session (the ROS side's router, --ros-connect) to
each robot's scan, neighbour ids and neighbours, by the data keys and with the liveliness tokens
rmw_zenoh_cpp uses (agent/ros/keys.py), and make readings by agent/ros/readings.py. Only sensing comes
from there: the mission, the start and the robots' own messages stay on swarmpath's keys.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import itertools
from collections import Counter
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import zenoh

from agent.core.types import SensorReading
from agent.flags import integer, real
from agent.ros import cdr, keys
from agent.ros.readings import RobotTopics
from agent.zenoh.hub import Hub, undeclare

# what a robot's three topics are read as, in the order a driver publishes them
_KINDS = (("scan", cdr.LASER_SCAN), ("neighbour_ids", cdr.UINT32_ARRAY), ("neighbours", cdr.POSE_ARRAY))


@dataclass(frozen=True)
class RosTopics:
    """Where a robot's sensing is: each name a template, {id} the robot's id."""

    scan: str = "/robot_{id}/scan"
    neighbours: str = "/robot_{id}/neighbours"
    neighbour_ids: str = "/robot_{id}/neighbour_ids"
    frame: str = "robot_{id}"
    domain: int = 0
    scan_noise: float = 0.0  # [m]

    def names(self, rid: int) -> dict[str, str]:
        return {
            "scan": self.scan.format(id=rid),
            "neighbours": self.neighbours.format(id=rid),
            "neighbour_ids": self.neighbour_ids.format(id=rid),
        }

    def check(self, ids: list[int]) -> None:
        """ValueError unless every robot gets its own topics."""
        for name in (self.scan, self.neighbours, self.neighbour_ids):
            try:
                topics = {name.format(id=rid) for rid in ids}
            except (KeyError, IndexError, ValueError) as exc:
                raise ValueError(f"topic {name!r}: only {{id}} may be named ({exc})") from None
            if len(topics) != len(ids):
                raise ValueError(f"topic {name!r} is the same for several robots: name {{id}} in it")
            for topic in topics:
                keys.data_key(self.domain, topic, cdr.LASER_SCAN, "x")  # ValueError if not a topic name


def add_ros_sensor_args(parser: argparse.ArgumentParser) -> None:
    d = RosTopics()
    g = parser.add_argument_group("ROS 2 sensing (--sensors ros; docs/ros2.md)")
    g.add_argument(
        "--sensors",
        choices=("world", "ros"),
        default="world",
        help="where the readings come from: the world service (default), or ROS 2 topics over rmw_zenoh",
    )
    g.add_argument(
        "--ros-connect",
        action="append",
        metavar="ENDPOINT",
        help="the ROS side's Zenoh router (rmw_zenohd; repeatable; default tcp/127.0.0.1:7447)",
    )
    g.add_argument("--ros-domain", type=integer(0, 232), default=0, metavar="N", help="ROS_DOMAIN_ID (0)")
    for flag, attr, what in (
        ("--scan", "scan", "sensor_msgs/msg/LaserScan"),
        ("--neighbours", "neighbours", "geometry_msgs/msg/PoseArray, one pose a neighbour"),
        ("--neighbour-ids", "neighbour_ids", "std_msgs/msg/UInt32MultiArray, the ids of the poses"),
    ):
        g.add_argument(
            flag,
            default=getattr(d, attr),
            metavar="TOPIC",
            help=f"{what}; {{id}} is the robot's id (%(default)s)",
        )
    g.add_argument(
        "--ros-frame", default=d.frame, metavar="FRAME", help="the frame those messages are in (%(default)s)"
    )
    g.add_argument(
        "--scan-noise",
        type=real(0.0),
        default=0.0,
        metavar="M",
        help="sigma of the scan's noise [m], which a LaserScan does not carry (0)",
    )


def ros_from_args(args: argparse.Namespace, ids: list[int]) -> tuple[RosTopics, zenoh.Config] | None:
    """The topics and the ROS side's session config with --sensors ros, else None; ValueError."""
    if getattr(args, "sensors", "world") != "ros":
        return None
    from agent.zenoh.config import make_config

    topics = RosTopics(args.scan, args.neighbours, args.neighbour_ids, args.ros_frame, args.ros_domain,
                       args.scan_noise)  # fmt: skip
    topics.check(ids)
    # A peer that keeps trying the router, as rmw_zenoh's sessions are: an agent may start before
    # the ROS side's router (swarmpath run starts the world, which is that router, beside the agents)
    endpoints = args.ros_connect or ["tcp/127.0.0.1:7447"]
    return topics, make_config("peer", connect=endpoints, cfg_set=["connect/exit_on_failure:false"])


class _RosSensing:
    """The subscriptions and tokens of some robots' topics on one session, and their books."""

    def __init__(self, hub: Hub, topics: RosTopics, ids: Iterable[int], timeout: float) -> None:
        self.hub = hub
        self.timeout = timeout
        self.books = {rid: RobotTopics(rid, topics.frame.format(id=rid), scan_noise=topics.scan_noise)
                      for rid in ids}  # fmt: skip
        self._known = asyncio.Event()
        self._unknown = set(self.books)  # robots without a first reading yet
        self._declared: list[Any] = []
        node = keys.Node(topics.domain, str(hub.session.zid()), next(_ENTITY_IDS), "swarmpath_sensing")
        live = hub.session.liveliness()
        self._declared.append(live.declare_token(node.token()))
        for rid, book in self.books.items():
            for kind, msgtype in _KINDS:
                topic = topics.names(rid)[kind]
                take = getattr(book, kind)
                key = keys.data_key(topics.domain, topic, msgtype, "*")  # any type hash: Humble has none
                self._declared.append(hub.session.declare_subscriber(key, self._callback(rid, take)))
                self._declared.append(
                    live.declare_token(
                        node.subscriber_token(next(_ENTITY_IDS), topic, msgtype, cdr.TYPE_HASH[msgtype])
                    )
                )

    def _callback(self, rid: int, take: Callable[[bytes, bytes | None], bool]) -> Any:
        hub = self.hub

        def on_loop(arg: tuple[bytes, bytes | None]) -> None:
            if take(*arg):
                self._changed(rid)

        def on_sample(s: zenoh.Sample) -> None:
            att = s.attachment
            hub.handoff(on_loop, (s.payload.to_bytes(), None if att is None else att.to_bytes()))

        return zenoh.handlers.Callback(on_sample, indirect=False)

    def _changed(self, rid: int) -> None:
        if self._unknown:
            self._unknown.discard(rid)
            if not self._unknown:
                self._known.set()

    def refused(self) -> Mapping[str, int]:
        out: Counter[str] = Counter()
        for b in self.books.values():
            out.update(b.refused)
        return out

    async def wait_ready(self) -> None:
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(self.timeout):
                await self._known.wait()
        if self._unknown:
            missing = sorted(self._unknown)[:10]
            raise TimeoutError(f"no reading of robots {missing} from their ROS 2 topics")

    def close(self) -> None:
        for d in reversed(self._declared):
            with contextlib.suppress(Exception):  # the session may be closing already
                undeclare(d)
        self._declared.clear()


# node and entity ids, unique within the process (so within each of its sessions), as rmw_zenoh's are
_ENTITY_IDS = itertools.count()


class RosSensors(_RosSensing):
    """One robot's sensing from its ROS 2 topics."""

    def __init__(self, hub: Hub, topics: RosTopics, rid: int, *, timeout: float = 120.0) -> None:
        super().__init__(hub, topics, (rid,), timeout)
        self.rid = rid
        self.book = self.books[rid]
        self.version: int | None = None  # the reading's stamp [s] (agent/ros/readings.py)
        self._on_change: Callable[[], None] | None = None

    def bind(self, on_change: Callable[[], None]) -> None:
        self._on_change = on_change

    def _changed(self, rid: int) -> None:
        first = not self._known.is_set()
        self.version = self.book.version
        super()._changed(rid)
        if not first and self._on_change is not None:
            self._on_change()

    def reading(self, round_no: int) -> SensorReading | None:
        return self.book.reading


class BulkRosSensors(_RosSensing):
    """The sensing of every robot of a packed process from their ROS 2 topics."""

    def __init__(self, hub: Hub, topics: RosTopics, ids: Iterable[int], *, timeout: float = 120.0) -> None:
        super().__init__(hub, topics, ids, timeout)
        self._on_change: Callable[[set[int]], None] | None = None
        # kept as they change: the packed loop reads them on every wake-up with a change
        self._readings: dict[int, SensorReading | None] = {}
        self._versions: dict[int, int] = {}
        self.versions: Mapping[int, int] = self._versions  # per robot, its reading's stamp [s]

    def bind(self, on_change: Callable[[set[int]], None]) -> None:
        self._on_change = on_change

    def _changed(self, rid: int) -> None:
        ready = self._known.is_set()
        book = self.books[rid]
        self._readings[rid], self._versions[rid] = book.reading, book.version
        super()._changed(rid)
        if ready and self._on_change is not None:
            self._on_change({rid})

    def readings(self) -> Mapping[int, SensorReading | None]:
        return self._readings
