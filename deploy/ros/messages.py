"""A frame (deploy/ros/frames.py) as ROS 2 messages, all in the `world` frame, robots as `robot_<id>`.

The message classes, their CDR (little-endian, header 00 01 00 00) and their RIHS01 type hashes are
rosbags' Humble store; every type used here has the same definition and hash from Humble to the
newest distribution (tests/test_ros.py checks it), so one recording plays on all of them.

    /tf                   tf2_msgs/msg/TFMessage            world -> robot_<id>, the true poses
    /swarmpath/tree       visualization_msgs/msg/MarkerArray next hops (LINE_LIST), robots by class
                                                             (SPHERE_LIST), start and goal (SPHERE)
    /swarmpath/path       nav_msgs/msg/Path                  the object's poses along the path, its
                                                             long axis as each pose's yaw
    /swarmpath/footprints visualization_msgs/msg/MarkerArray one LINE_STRIP per pose (red: collides),
                                                             obstacles and doors (closed: filled)
    /swarmpath/robots     diagnostic_msgs/msg/DiagnosticArray per robot: class, cost, next hop, round;
                                                             and "swarmpath": the path and its cost
    /robot_<id>/scan      sensor_msgs/msg/LaserScan          the scan as the robot sensed it (only a
                                                             scenario with scans; when the world changed)
    /swarmpath/object     visualization_msgs/msg/MarkerArray the carried object (`run --carry`): a CUBE
                                                             of its size where it is, coloured by its
                                                             status; and world -> object on /tf
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore
from shapely.geometry import Polygon

from deploy.ros.frames import Frame, Robot
from sim_world.carry import footprints
from sim_world.scenario import Scenario

STORE = Stores.ROS2_HUMBLE
WORLD_FRAME = "world"
TF, TREE, PATH, FOOTPRINTS, ROBOTS = (
    "/tf",
    "/swarmpath/tree",
    "/swarmpath/path",
    "/swarmpath/footprints",
    "/swarmpath/robots",
)
OBJECT = "/swarmpath/object"
OBJECT_FRAME = "object"
TYPES = {
    OBJECT: "visualization_msgs/msg/MarkerArray",
    TF: "tf2_msgs/msg/TFMessage",
    TREE: "visualization_msgs/msg/MarkerArray",
    PATH: "nav_msgs/msg/Path",
    FOOTPRINTS: "visualization_msgs/msg/MarkerArray",
    ROBOTS: "diagnostic_msgs/msg/DiagnosticArray",
}
SCAN_TYPE = "sensor_msgs/msg/LaserScan"
SUMMARY = "swarmpath"  # the DiagnosticStatus of the whole swarm (path, path cost, round)

# RGBA: the classes as network.png draws them, a robot whose agent is not live, one not reported yet
CLASS_RGBA = {"S": (0.17, 0.63, 0.17, 1.0), "SM": (1.0, 0.5, 0.05, 1.0), "U": (0.84, 0.15, 0.16, 1.0)}
DEAD_RGBA = (0.2, 0.2, 0.2, 0.5)
UNKNOWN_RGBA = (0.7, 0.7, 0.7, 1.0)
TREE_RGBA = (0.12, 0.47, 0.71, 1.0)
FREE_RGBA = (1.0, 0.6, 0.0, 0.8)
HIT_RGBA = (0.9, 0.0, 0.0, 1.0)
WALL_RGBA = (0.3, 0.3, 0.3, 1.0)
DOOR_RGBA = (0.55, 0.35, 0.15, 1.0)
# the carried object by its status (sim_world/transport/stepper.py Status)
OBJECT_RGBA = {
    "moving": (0.12, 0.47, 0.71, 0.8),
    "waiting": (1.0, 0.6, 0.0, 0.8),
    "arrived": (0.17, 0.63, 0.17, 0.8),
    "stopped": (0.84, 0.15, 0.16, 0.8),
}
OBJECT_H = 0.02  # [m] the cube's height: a box seen from above
LINE_W = 0.004  # [m] line width
ROBOT_D = 0.025  # [m] a robot's sphere


def robot_frame(rid: int) -> str:
    return f"robot_{rid}"


def scan_topic(rid: int) -> str:
    return f"/{robot_frame(rid)}/scan"


@dataclass(frozen=True)
class Message:
    topic: str
    msgtype: str
    msg: Any


class Builder:
    """The messages of one run's frames, from its scenario (the obstacles, doors, start and goal)."""

    def __init__(self, scenario: Scenario, typestore: Typestore | None = None) -> None:
        self.ts = typestore or get_typestore(STORE)
        self.scenario = scenario
        # the classes rosbags makes at run time: their fields and constants are the message's
        t: Any = self.ts.types
        self.t: Any = t
        self._h, self._time = t["std_msgs/msg/Header"], t["builtin_interfaces/msg/Time"]
        self._pt, self._rgba = t["geometry_msgs/msg/Point"], t["std_msgs/msg/ColorRGBA"]
        self._pose, self._q = t["geometry_msgs/msg/Pose"], t["geometry_msgs/msg/Quaternion"]
        self._marker: Any = t["visualization_msgs/msg/Marker"]
        self._fill = {name: _triangles(Polygon(poly)) for name, poly in self._door_polygons()}

    def _door_polygons(self) -> Iterator[tuple[str, list[tuple[float, float]]]]:
        for d in self.scenario.doors:
            yield d.name, [(float(x), float(y)) for x, y in d.polygon]

    def serialize(self, m: Message) -> bytes:
        return bytes(self.ts.serialize_cdr(m.msg, m.msgtype))

    def messages(self, frame: Frame, stamp_ns: int) -> list[Message]:
        """The frame's messages, stamped at stamp_ns [ns since the epoch]."""
        h = self._header(stamp_ns)
        out = [
            Message(TF, TYPES[TF], self._tf(frame, h)),
            Message(TREE, TYPES[TREE], self._tree(frame, h)),
            Message(PATH, TYPES[PATH], self._path(frame, h)),
            Message(FOOTPRINTS, TYPES[FOOTPRINTS], self._footprints(frame, h)),
            Message(ROBOTS, TYPES[ROBOTS], self._diagnostics(frame, h)),
        ]
        if frame.carried is not None:
            out.append(Message(OBJECT, TYPES[OBJECT], self._object(frame.carried, h)))
        if frame.scans and self.scenario.scan is not None:
            out += [
                Message(scan_topic(i), SCAN_TYPE, self._scan(i, s, stamp_ns)) for i, s in frame.scans.items()
            ]
        return out

    # --- pieces --------------------------------------------------------------------------------------

    def _header(self, stamp_ns: int, frame_id: str = WORLD_FRAME) -> Any:
        sec, nsec = divmod(stamp_ns, 1_000_000_000)
        return self._h(stamp=self._time(sec=sec, nanosec=nsec), frame_id=frame_id)

    def _quat(self, yaw: float) -> Any:
        return self._q(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))

    def _p(self, x: float, y: float, z: float = 0.0) -> Any:
        return self._pt(x=float(x), y=float(y), z=float(z))

    def _c(self, rgba: tuple[float, float, float, float]) -> Any:
        return self._rgba(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])

    def _m(
        self, h: Any, ns: str, mid: int, kind: int, points: list[Any], rgba: Any, width: float, **kw: Any
    ) -> Any:
        t = self.t
        return self._marker(
            header=h,
            ns=ns,
            id=mid,
            type=kind,
            action=kw.pop("action", 0),
            pose=kw.pop("pose", self._pose(position=self._p(0, 0), orientation=self._quat(0.0))),
            scale=kw.pop("scale", t["geometry_msgs/msg/Vector3"](x=width, y=width, z=width)),
            color=self._c(rgba),
            lifetime=t["builtin_interfaces/msg/Duration"](sec=0, nanosec=0),
            frame_locked=False,
            points=points,
            colors=kw.pop("colors", []),
            texture_resource="",
            texture=t["sensor_msgs/msg/CompressedImage"](header=h, format="", data=np.empty(0, np.uint8)),
            uv_coordinates=[],
            text=kw.pop("text", ""),
            mesh_resource="",
            mesh_file=t["visualization_msgs/msg/MeshFile"](filename="", data=np.empty(0, np.uint8)),
            mesh_use_embedded_materials=False,
        )

    def _tf(self, frame: Frame, h: Any) -> Any:
        t = self.t
        transforms = [
            t["geometry_msgs/msg/TransformStamped"](
                header=h,
                child_frame_id=robot_frame(r.id),
                transform=t["geometry_msgs/msg/Transform"](
                    translation=t["geometry_msgs/msg/Vector3"](x=r.x, y=r.y, z=0.0),
                    rotation=self._quat(r.heading),
                ),
            )
            for r in frame.robots
        ]
        if frame.carried is not None:
            x, y, theta = frame.carried["pose"]
            transforms.append(
                t["geometry_msgs/msg/TransformStamped"](
                    header=h,
                    child_frame_id=OBJECT_FRAME,
                    transform=t["geometry_msgs/msg/Transform"](
                        translation=t["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=0.0),
                        rotation=self._quat(float(theta)),
                    ),
                )
            )
        return t["tf2_msgs/msg/TFMessage"](transforms=transforms)

    def _object(self, carried: Any, h: Any) -> Any:
        t, obj = self.t, self.scenario.obj
        x, y, theta = carried["pose"]
        pose = self._pose(position=self._p(x, y, OBJECT_H / 2), orientation=self._quat(float(theta)))
        size = t["geometry_msgs/msg/Vector3"](x=obj.length, y=obj.width, z=OBJECT_H)
        rgba = OBJECT_RGBA.get(carried["status"], UNKNOWN_RGBA)
        text = carried["status"] + (f": {carried['reason']}" if carried.get("reason") else "")
        cube = self._m(h, "object", 0, self._marker.CUBE, [], rgba, 1.0, pose=pose, scale=size, text=text)
        return t["visualization_msgs/msg/MarkerArray"](markers=[cube])

    def _tree(self, frame: Frame, h: Any) -> Any:
        M = self._marker
        at: dict[int | None, Robot] = {r.id: r for r in frame.robots}
        edges = []
        for r in frame.robots:
            nxt = at.get(r.next_hop) if r.next_hop is not None else None
            if r.alive and nxt is not None:
                edges += [self._p(r.x, r.y), self._p(nxt.x, nxt.y)]
        colors = [self._c(_robot_rgba(r.cls, r.alive)) for r in frame.robots]
        dots = [self._p(r.x, r.y) for r in frame.robots]
        markers = [
            self._m(h, "tree", 0, M.LINE_LIST, edges, TREE_RGBA, LINE_W),
            self._m(h, "robots", 0, M.SPHERE_LIST, dots, UNKNOWN_RGBA, ROBOT_D, colors=colors),
        ]
        for ns, rid, rgba in (
            ("start", self.scenario.start, (0.1, 0.3, 1.0, 0.6)),
            ("goal", self.scenario.goal, (0.0, 0.8, 0.2, 0.6)),
        ):
            end = at.get(rid)
            if end is not None:
                pose = self._pose(position=self._p(end.x, end.y), orientation=self._quat(0.0))
                markers.append(self._m(h, ns, 0, M.SPHERE, [], rgba, 2.5 * ROBOT_D, pose=pose, text=ns))
        return self.t["visualization_msgs/msg/MarkerArray"](markers=markers)

    def _path(self, frame: Frame, h: Any) -> Any:
        t = self.t
        poses = [
            t["geometry_msgs/msg/PoseStamped"](
                header=h, pose=self._pose(position=self._p(x, y), orientation=self._quat(theta))
            )
            for x, y, theta in frame.poses.tolist()
        ]
        return t["nav_msgs/msg/Path"](header=h, poses=poses)

    def _footprints(self, frame: Frame, h: Any) -> Any:
        M = self._marker
        # DELETEALL first: the number of poses changes with the path, and stale ones must go
        markers = [self._m(h, "", 0, M.LINE_STRIP, [], FREE_RGBA, LINE_W, action=M.DELETEALL)]
        for k, (corners, hit) in enumerate(
            zip(footprints(frame.poses, self.scenario.obj), frame.collides, strict=True)
        ):
            ring = [self._p(x, y) for x, y in corners.tolist()]
            markers.append(
                self._m(
                    h, "footprints", k, M.LINE_STRIP, ring + ring[:1], HIT_RGBA if hit else FREE_RGBA, LINE_W
                )
            )
        for k, poly in enumerate(self.scenario.obstacles):
            tris = [self._p(x, y) for x, y in _triangles(Polygon(poly))]
            markers.append(self._m(h, "obstacles", k, M.TRIANGLE_LIST, tris, WALL_RGBA, 1.0))
        for k, (name, outline) in enumerate(self._door_polygons()):
            if frame.doors.get(name, False):
                pts = [self._p(x, y) for x, y in self._fill[name]]
                markers.append(self._m(h, "doors", k, M.TRIANGLE_LIST, pts, DOOR_RGBA, 1.0, text=name))
            else:
                ring = [self._p(x, y) for x, y in outline]
                markers.append(
                    self._m(h, "doors", k, M.LINE_STRIP, ring + ring[:1], DOOR_RGBA, LINE_W, text=name)
                )
        return self.t["visualization_msgs/msg/MarkerArray"](markers=markers)

    def _diagnostics(self, frame: Frame, h: Any) -> Any:
        t = self.t
        kv, status = t["diagnostic_msgs/msg/KeyValue"], t["diagnostic_msgs/msg/DiagnosticStatus"]

        def text(v: object) -> str:
            return "" if v is None else repr(v) if isinstance(v, float) else str(v)

        rows = []
        for r in frame.robots:
            level = status.STALE if not r.alive else status.WARN if r.cls in (None, "U") else status.OK
            values = [
                kv(key="class", value=r.cls or ""),
                kv(key="cost", value=text(r.cost)),
                kv(key="next_hop", value=text(r.next_hop)),
                kv(key="round", value=str(frame.round)),
            ]
            name = robot_frame(r.id)
            rows.append(status(level=level, name=name, message=r.cls or "", hardware_id=name, values=values))
        summary = [
            kv(key="path", value=" ".join(map(str, frame.path))),
            kv(key="path_cost", value=text(frame.path_cost)),
            kv(key="round", value=str(frame.round)),
            kv(key="collisions", value=str(int(frame.collides.sum()))),
        ]
        level = status.OK if frame.path else status.WARN
        rows.append(status(level=level, name=SUMMARY, message="", hardware_id=SUMMARY, values=summary))
        return t["diagnostic_msgs/msg/DiagnosticArray"](header=h, status=rows)

    def _scan(self, rid: int, ranges: tuple[float, ...], stamp_ns: int) -> Any:
        spec = self.scenario.scan
        assert spec is not None
        step = 2 * math.pi / spec.beams  # beam k looks along 2 pi k / B in the robot's frame
        return self.t[SCAN_TYPE](
            header=self._header(stamp_ns, robot_frame(rid)),
            angle_min=0.0,
            angle_max=step * (spec.beams - 1),
            angle_increment=step,
            time_increment=0.0,
            scan_time=0.0,
            range_min=0.0,
            range_max=spec.max_range,
            ranges=np.asarray(ranges, dtype=np.float32),
            intensities=np.empty(0, dtype=np.float32),
        )


def _robot_rgba(cls: str | None, alive: bool) -> tuple[float, float, float, float]:
    if not alive:
        return DEAD_RGBA
    return CLASS_RGBA.get(cls or "", UNKNOWN_RGBA)


def _triangles(poly: Polygon) -> list[tuple[float, float]]:
    """The polygon as triangles (three corners each, flattened) for a TRIANGLE_LIST."""
    cdt = getattr(shapely, "constrained_delaunay_triangles", None)  # shapely >= 2.1 follows the edges
    tris = cdt(poly) if cdt is not None else shapely.delaunay_triangles(poly)
    out: list[tuple[float, float]] = []
    for tri in getattr(tris, "geoms", []):
        if cdt is None and not poly.contains(tri.representative_point()):
            continue
        out += [(float(x), float(y)) for x, y in list(tri.exterior.coords)[:3]]
    return out
