"""A ROS 2 sensor driver for the tests, written from the specification rather than from the binding:
rosbags' CDR, rmw_zenoh's data key, its 33-byte attachment and its liveliness tokens, as a simulator
such as Gazebo would publish each robot's sensing (docs/ros2.md, "A robot's sensors from ROS 2").

For robot i of a World it publishes what the world service would give it:
- /robot_<i>/scan: a LaserScan of BEAMS beams whose first beam points at the world's nearest obstacle
  point (angle_min = its bearing) and reads its distance; every other beam is cast against the
  obstacles, the closed doors and the walls, so none is nearer (the nearest beam is the world's d_min)
- /robot_<i>/neighbour_ids, then /robot_<i>/neighbours: the ids, then one pose each in the robot's
  frame (position at range and bearing, yaw the relative heading)
"""

from __future__ import annotations

import math
import os
import struct
import threading
from typing import Any

import numpy as np
import shapely
import zenoh
from rosbags.typesys import Stores, get_typestore

from agent.ros import readings as rd
from sim_world.world import World

TS = get_typestore(Stores.ROS2_HUMBLE)
SCAN = "sensor_msgs/msg/LaserScan"
POSES = "geometry_msgs/msg/PoseArray"
IDS = "std_msgs/msg/UInt32MultiArray"
BEAMS = 90


def dds_name(msgtype: str) -> str:
    pkg, kind, name = msgtype.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def data_key(domain: int, topic: str, msgtype: str) -> str:
    return f"{domain}/{topic.lstrip('/')}/{dds_name(msgtype)}/{TS.hash_rihs01(msgtype)}"


def header(stamp_ns: int, frame: str) -> Any:
    t = TS.types
    stamp = t["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
    return t["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)


def scan(frame: str, angle_min: float, ranges: Any, *, increment: float | None = None, stamp: int = 0) -> Any:
    inc = 2 * math.pi / len(ranges) if increment is None else increment
    return TS.types[SCAN](
        header=header(stamp, frame), angle_min=angle_min, angle_max=angle_min + inc * (len(ranges) - 1),
        angle_increment=inc, time_increment=0.0, scan_time=0.0, range_min=0.0,
        range_max=float(np.max(ranges)) if len(ranges) else 1.0,
        ranges=np.asarray(ranges, np.float32), intensities=np.empty(0, np.float32),
    )  # fmt: skip


def poses(frame: str, nbs: Any, stamp: int = 0) -> Any:
    t = TS.types
    out = [
        t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=n.range * math.cos(n.bearing), y=n.range * math.sin(n.bearing), z=0.0),
            orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(n.rel_heading / 2), w=math.cos(n.rel_heading / 2)),
        )
        for n in nbs
    ]  # fmt: skip
    return t[POSES](header=header(stamp, frame), poses=out)


def ids(values: list[int]) -> Any:
    t = TS.types
    layout = t["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
    return t[IDS](layout=layout, data=np.asarray(values, np.uint32))


def cdr(msg: Any, msgtype: str) -> bytes:
    return bytes(TS.serialize_cdr(msg, msgtype))


def cast_scans(world: World) -> dict[int, tuple[float, float, np.ndarray]]:
    """Per robot: (its d_min, the bearing of its nearest point, BEAMS beams from that bearing)."""
    readings = world.sense_all()
    boundary = world.obstacle_geometry().boundary
    xmin, ymin, xmax, ymax = world.bounds
    reach = 2 * math.hypot(xmax - xmin, ymax - ymin)
    out = {}
    for rid, r in readings.items():
        x, y, heading = world.pose(rid)
        a0 = float(np.float32(r.obstacle_bearing))  # what angle_min carries
        angle = heading + a0 + 2 * math.pi * np.arange(BEAMS) / BEAMS
        c, s = np.cos(angle), np.sin(angle)
        with np.errstate(divide="ignore"):  # robots are inside the bounds: the wall ahead is positive
            walls = np.minimum(
                np.maximum((xmax - x) / c, (xmin - x) / c), np.maximum((ymax - y) / s, (ymin - y) / s)
            )
        lines = shapely.linestrings(np.stack([np.stack([np.full(BEAMS, x), np.full(BEAMS, y)], 1),
                                              np.stack([x + reach * c, y + reach * s], 1)], 1))  # fmt: skip
        hits = shapely.distance(shapely.points(x, y), shapely.intersection(lines, boundary))
        beams = np.fmin(walls, hits)  # NaN where a ray meets no obstacle: the wall
        beams = np.maximum(beams, r.obstacle_range)  # nothing is nearer than the nearest point
        beams[0] = r.obstacle_range
        out[rid] = (r.obstacle_range, a0, beams)
    return out


def bad_samples(att: bytes, frame: str = "robot_5") -> list[tuple[str, str, bytes, bytes | None]]:
    """(reason, kind, payload, attachment) of every kind of bad input the binding must refuse."""
    good_scan = cdr(scan(frame, 0.0, [1.0, 2.0]), SCAN)
    out = [
        (rd.SCAN_RANGES, "scan", cdr(scan(frame, 0.0, [1.0, math.nan]), SCAN), att),
        (rd.SCAN_RANGES, "scan", cdr(scan(frame, 0.0, [math.inf, 1.0]), SCAN), att),
        (rd.SCAN_RANGES, "scan", cdr(scan(frame, 0.0, [-0.5, 1.0]), SCAN), att),
        (rd.SCAN_RANGES, "scan", cdr(scan(frame, 0.0, [], increment=1.0), SCAN), att),
        (
            rd.SCAN_ANGLES,
            "scan",
            cdr(scan(frame, 0.0, [1.0, 2.0], increment=0.0), SCAN),
            att,
        ),
        (rd.SCAN_ANGLES, "scan", cdr(scan(frame, math.nan, [1.0, 2.0]), SCAN), att),
        (rd.FRAME, "scan", cdr(scan("map", 0.0, [1.0, 2.0]), SCAN), att),
        (rd.FRAME, "neighbours", cdr(poses("robot_6", []), POSES), att),
        (rd.ATTACHMENT, "scan", good_scan, None),
        (rd.ATTACHMENT, "scan", good_scan, att[:-1]),
        (rd.CDR, "scan", b"\x07\x07\x00\x00" + good_scan[4:], att),
        (rd.CDR, "neighbours", b"", att),
        (rd.CDR, "neighbour_ids", b"\x00\x01\x00\x00\xff\xff\xff\xff", att),
        (rd.NEIGHBOUR_IDS, "neighbour_ids", cdr(ids([5]), IDS), att),  # its own id
        (rd.NEIGHBOUR_IDS, "neighbour_ids", cdr(ids([2, 2]), IDS), att),
    ]
    # cut anywhere, a LaserScan is refused (the intensities' count is its last field)
    out += [(rd.CDR, "scan", good_scan[:n], att) for n in range(len(good_scan))]
    return out


class Driver:
    """One ROS 2 node on a Zenoh session publishing robots' sensing, and republishing it every
    `every` seconds, as a driver publishes at its rate (a subscriber that comes late is volatile)."""

    def __init__(self, session: zenoh.Session, *, domain: int = 0, every: float = 0.3) -> None:
        self.session, self.domain, self.every = session, domain, every
        self.zid = str(session.zid())
        self._tokens = [
            session.liveliness().declare_token(f"@ros2_lv/{domain}/{self.zid}/0/0/NN/%/%/sim_driver")
        ]
        self._pubs: dict[str, tuple[Any, bytes, list[int]]] = {}
        self._world: World | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def put(self, topic: str, msgtype: str, payload: bytes, attachment: bytes | None | str = "rmw") -> None:
        pub = self._pubs.get(topic)
        if pub is None:
            eid = len(self._pubs) + 1
            mangled = topic.replace("/", "%")
            qos = "::,10:,:,:,,"
            self._tokens.append(self.session.liveliness().declare_token(
                f"@ros2_lv/{self.domain}/{self.zid}/0/{eid}/MP/%/%/sim_driver/{mangled}/{dds_name(msgtype)}/"
                f"{TS.hash_rihs01(msgtype)}/{qos}"))  # fmt: skip
            declared = self.session.declare_publisher(data_key(self.domain, topic, msgtype),
                                                      reliability=zenoh.Reliability.RELIABLE)  # fmt: skip
            pub = self._pubs[topic] = (declared, os.urandom(16), [0])
        declared, gid, seq = pub
        seq[0] += 1
        if attachment == "rmw":
            attachment = struct.pack("<qqB", seq[0], 0, 16) + gid  # seq, source time, GID length, GID
        declared.put(payload, attachment=attachment)

    def publish(self, world: World) -> None:
        for rid, (_d, a0, beams) in cast_scans(world).items():
            frame = f"robot_{rid}"
            nbs = world.sense(rid).neighbors
            self.put(f"/robot_{rid}/scan", SCAN, cdr(scan(frame, a0, beams), SCAN))
            self.put(f"/robot_{rid}/neighbour_ids", IDS, cdr(ids([n.id for n in nbs]), IDS))
            self.put(f"/robot_{rid}/neighbours", POSES, cdr(poses(frame, nbs), POSES))

    def follow(self, world: World) -> None:
        """Publish this world's sensing from now on (at once, then at the driver's rate)."""
        with self._lock:
            self._world = world
            self.publish(world)
        if not self._thread.is_alive():
            self._thread.start()

    def _loop(self) -> None:
        while not self._stop.wait(self.every):
            with self._lock:
                if self._world is not None:
                    self.publish(self._world)

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(10)
        for declared, _gid, _seq in self._pubs.values():
            declared.undeclare()
        for t in self._tokens:
            t.undeclare()
